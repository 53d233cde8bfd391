"""The streaming confusion matrix and the paper's 0.5 confidence rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fewshot_seg.core.metric import ConfusionMatrix, threshold_predictions
from tests.support.ties import decisive_thresholded


def reference_iou(probs: np.ndarray, target: np.ndarray, threshold: float) -> tuple:
    """Independent per-class counting with boolean masks (no confusion matrix)."""
    c = probs.shape[1]
    best = probs.argmax(axis=1)
    confident = probs.max(axis=1) >= threshold
    labelled = target != 255
    iou = []
    for k in range(c):
        predicted = (best == k) & confident & labelled
        truth = (target == k) & labelled
        tp = np.sum(predicted & truth)
        fp = np.sum(predicted & ~truth)
        fn = np.sum(truth & ~predicted)
        union = tp + fp + fn
        iou.append(100.0 * tp / union if union else np.nan)
    unassigned = np.sum(labelled & ~confident) / max(np.sum(labelled), 1)
    return np.array(iou), unassigned, int(np.sum(labelled))


def random_case(seed: int, c: int = 5, empty_class: int | None = 4):
    rng = np.random.default_rng(seed)
    logits = rng.normal(size=(3, c, 17, 23)) * 2.0
    if empty_class is not None:  # never predicted, never true: its IoU must be null
        logits[:, empty_class] = -50.0
    probs = torch.softmax(torch.from_numpy(logits), dim=1).numpy().astype(np.float32)
    target = rng.integers(0, c - (empty_class is not None), size=(3, 17, 23))
    target[rng.random(target.shape) < 0.3] = 255  # sparse labels
    # An image whose every pixel is below 0.5: all unassigned, all false negatives.
    probs[2] = 1.0 / c
    return probs, target.astype(np.int64)


@pytest.mark.parametrize("threshold", [0.0, 0.5, 0.7])
def test_matches_independent_computation(threshold):
    probs, target = random_case(0)
    matrix = ConfusionMatrix(5, threshold=threshold)
    for b in range(3):  # streaming, one image at a time
        matrix.update(torch.from_numpy(probs[b : b + 1]), torch.from_numpy(target[b : b + 1]))
    iou, unassigned, pixels = reference_iou(probs, target, threshold)
    np.testing.assert_allclose(matrix.iou(), iou, equal_nan=True)
    assert np.isnan(matrix.iou()[4])
    assert matrix.miou() == pytest.approx(np.nanmean(iou))
    assert matrix.unassigned_fraction() == pytest.approx(unassigned)
    assert matrix.pixels == pixels
    if threshold == 0.0:
        assert matrix.unassigned_fraction() == 0.0
    else:
        # the all-uncertain image is unassigned in full
        assert matrix.unassigned_fraction() * pixels >= np.sum(target[2] != 255)


def test_threshold_changes_scores_where_it_should():
    probs, target = random_case(1, empty_class=None)
    low, high = ConfusionMatrix(5, threshold=0.0), ConfusionMatrix(5, threshold=0.5)
    for m in (low, high):
        m.update(torch.from_numpy(probs), torch.from_numpy(target))
    # Dropping unconfident pixels removes false positives and adds false negatives, never
    # true positives: per class TP can only fall.
    assert (np.diag(high.matrix[:, :5].numpy()) <= np.diag(low.matrix[:, :5].numpy())).all()
    assert high.unassigned_fraction() > 0 and low.unassigned_fraction() == 0
    assert not np.allclose(high.iou(), low.iou())


def test_torchmetrics_agreement_at_threshold_zero():
    torchmetrics = pytest.importorskip("torchmetrics")
    probs, target = random_case(2, empty_class=None)
    matrix = ConfusionMatrix(5, threshold=0.0)
    matrix.update(torch.from_numpy(probs), torch.from_numpy(target))
    jaccard = torchmetrics.classification.MulticlassJaccardIndex(
        5, average="none", ignore_index=255
    )
    expected = jaccard(torch.from_numpy(probs).argmax(1), torch.from_numpy(target)).numpy()
    np.testing.assert_allclose(matrix.iou(), 100 * expected, rtol=1e-6)


def test_predictions_logits_merge_and_json():
    probs, target = random_case(3)
    # update_logits takes the softmax of these logits, the probabilities again within float32
    # rounding (~1e-7): the two matrices below are equal only if no pixel's class rests on it.
    assert decisive_thresholded(probs, axis=1, threshold=0.5, tol=1e-5).all()
    logits = torch.log(torch.from_numpy(probs))
    a = ConfusionMatrix(5)
    a.update_logits(logits, torch.from_numpy(target))
    # Class PNGs mark unassigned pixels with 255; the counts must be the same.
    pred = threshold_predictions(torch.from_numpy(probs), 0.5)
    pred[pred == 5] = 255
    b = ConfusionMatrix(5)
    b.update_predictions(pred[:2], torch.from_numpy(target[:2]))
    c = ConfusionMatrix(5)
    c.update_predictions(pred[2:], torch.from_numpy(target[2:]))
    b.merge(c)
    assert torch.equal(a.matrix, b.matrix)
    names = ["a", "b", "c", "d", "e"]
    doc = a.to_dict(names, "toy")
    assert set(doc) == {
        "ontology",
        "threshold",
        "classes",
        "iou",
        "miou",
        "pixels",
        "unassigned_fraction",
    }
    assert doc["iou"]["e"] is None and doc["threshold"] == 0.5 and doc["classes"] == names
    assert doc["miou"] == pytest.approx(np.mean([v for v in doc["iou"].values() if v is not None]))


def test_hand_computed_case():
    # 2 classes; pixel: (true, prob of class 0)
    target = torch.tensor([[[0, 0, 1, 1, 255]]])
    p0 = torch.tensor([[[0.9, 0.45, 0.2, 0.6, 0.9]]])
    probs = torch.stack([p0, 1 - p0], dim=1)
    m = ConfusionMatrix(2, threshold=0.5)
    m.update(probs, target)
    # class 0: TP 1 (pixel 0), FN 1 (pixel 1: argmax class 1 at 0.55 -> FP of 1), FP 1 (pixel 3)
    # class 1: TP 1 (pixel 2), FP 1 (pixel 1), FN 1 (pixel 3)
    np.testing.assert_allclose(m.iou(), [100 / 3, 100 / 3])
    m2 = ConfusionMatrix(2, threshold=0.95)
    m2.update(probs, target)
    assert m2.unassigned_fraction() == 1.0 and m2.pixels == 4
    np.testing.assert_allclose(m2.iou(), [0.0, 0.0])  # all FN, no FP: IoU 0, not null
    assert np.isnan(ConfusionMatrix(2).miou())
