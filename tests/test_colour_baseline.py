"""The colour-only baseline.

A per-pixel RGB classifier fitted on sparse labels, scored by the project's metric at the 0.5
rule.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.evaluate.colour_baseline import evaluate_colour_baseline, fit_colour_baseline
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb

RED, GREEN, GREY = (200, 40, 40), (40, 180, 60), (128, 128, 128)


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(RGB, offroad6 label).

    Red ground (0), green vegetation (2), and obstacle (3) and water (4) that share one grey:
    colour tells the first two apart, not the last two.
    """
    label = np.zeros((32, 48), np.uint8)
    label[:, 24:] = 2
    label[4:12, 4:12] = 3
    label[20:28, 30:40] = 4
    rgb = np.zeros((32, 48, 3), np.uint8)
    for cls, colour in ((0, RED), (2, GREEN), (3, GREY), (4, GREY)):
        rgb[label == cls] = colour
    noise = rng.integers(-6, 7, rgb.shape)
    return np.clip(rgb.astype(int) + noise, 0, 255).astype(np.uint8), label


def _dataset(root, n: int, seed: int, sparse: bool):
    rng = np.random.default_rng(seed)
    with DatasetWriter(root, DatasetInfo("toy", "offroad6", biome="toy")) as writer:
        for i in range(n):
            rgb, label = _scene(rng)
            if sparse:  # keep a few labelled stripes, as sparse labels do
                keep = np.zeros_like(label, bool)
                keep[::4] = True
                label = np.where(keep, label, 255).astype(np.uint8)
            image = writer.image_relpath(f"s{i}", ".png")
            write_rgb(writer.root / image, rgb)
            writer.add(id=f"s{i}", image=image, label=writer.write_label(f"s{i}", label),
                       split="test", source="toy")  # fmt: skip
    return root


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("colour")
    return _dataset(root / "train", 6, 0, sparse=True), _dataset(root / "test", 4, 1, False)


def test_fits_colour_and_cannot_split_classes_of_one_colour(toy, tmp_path):
    from fewshot_seg.formats.dataset import read_dataset

    train, test = toy
    pairs = [(s.image, s.label) for s in read_dataset(train).samples()]
    baseline = fit_colour_baseline(pairs, num_classes=6)
    result = evaluate_colour_baseline(baseline, test, tmp_path / "eval")
    iou = result.metrics["iou"]
    # Red and green are unmistakable; obstacle and water share their grey, so each grey
    # pixel is a toss-up (about 0.5 each): neither is reliably found.
    assert iou["ground"] > 95 and iou["vegetation"] > 95
    assert iou["obstacle"] < 60 and iou["water"] < 60
    assert iou["grass"] is None and iou["sky"] is None  # no pixels of them anywhere
    # The report folder is a model's (`fewshot eval`), from the baseline's probabilities.
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert saved["miou"] == pytest.approx(result.metrics["miou"])
    # ... and its numbers are the project's metric of those probabilities at 0.5.
    matrix = ConfusionMatrix(6, 0.5)
    for sample in read_dataset(test).samples():
        from fewshot_seg.formats.images import read_label, read_rgb

        probs = baseline.probabilities(read_rgb(sample.image))
        label = torch.from_numpy(np.array(read_label(sample.label)))
        matrix.update(torch.from_numpy(probs)[None], label[None])
    assert matrix.miou() == pytest.approx(result.metrics["miou"], abs=1e-3)


def test_probabilities_sum_to_one_and_unseen_colours_borrow_from_neighbours(toy, tmp_path):
    from fewshot_seg.formats.dataset import read_dataset

    pairs = [(s.image, s.label) for s in read_dataset(toy[0]).samples()]
    baseline = fit_colour_baseline(pairs, num_classes=6, levels=32, smoothing=1.0)
    rgb = np.array([[RED, (210, 48, 36), (0, 0, 255)]], np.uint8)  # seen, near, far away
    probs = baseline.probabilities(rgb)
    assert probs.shape == (6, 1, 3) and probs.dtype == np.float32
    np.testing.assert_allclose(probs.sum(axis=0), 1, atol=1e-5)
    assert probs[0, 0, 0] > 0.9 and probs[0, 0, 1] > 0.9
    assert probs[:, 0, 2].max() < 0.5  # nothing like pure blue was labelled: unassigned
