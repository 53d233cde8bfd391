"""`fewshot eval` and the metric.

The paper's 0.5 confidence rule against independent computations, metrics.json per
docs/evaluation.md ("The 0.5 rule"), the report files, bad input.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.core.ontology import IGNORE_INDEX
from fewshot_seg.formats.dataset import read_dataset
from tests.support.evaluate import make_checkpoint, make_dataset, softmax

METRICS_KEYS = {
    "ontology", "threshold", "classes", "iou", "miou", "pixels", "unassigned_fraction", "scale",
    "refine",
}  # fmt: skip


def reference_iou(probs: list[np.ndarray], labels: list[np.ndarray], c: int, threshold: float):
    """Per-class TP / FP / FN by boolean masks over all images.

    Written independently of the bincount in the metric module: (iou percent with NaN for empty
    unions, unassigned share, labelled pixel count).
    """
    tp, fp, fn = np.zeros(c), np.zeros(c), np.zeros(c)
    unassigned = labelled = 0
    for p, y in zip(probs, labels, strict=True):
        keep = y != IGNORE_INDEX
        confident = p.max(axis=0) >= threshold
        arg = p.argmax(axis=0)
        labelled += keep.sum()
        unassigned += (keep & ~confident).sum()
        for k in range(c):
            predicted = keep & confident & (arg == k)
            truth = keep & (y == k)
            tp[k] += (predicted & truth).sum()
            fp[k] += (predicted & ~truth).sum()
            fn[k] += (truth & ~predicted).sum()
    union = tp + fp + fn
    iou = np.full(c, np.nan)
    iou[union > 0] = 100 * tp[union > 0] / union[union > 0]
    return iou, unassigned / labelled, int(labelled)


def random_case(seed: int = 0, c: int = 5):
    """Three images.

    Random confident-ish probabilities, ignore pixels, an all-unassigned image (uniform
    probabilities), and class c-1 neither labelled nor ever the argmax.
    """
    rng = np.random.default_rng(seed)
    probs, labels = [], []
    for i, (h, w) in enumerate([(9, 13), (7, 11), (8, 8)]):
        logits = rng.normal(0, 2.0, size=(c, h, w))
        logits[c - 1] = -50  # never the argmax: an empty class
        p = softmax(logits)
        if i == 1:
            p = np.full((c, h, w), 1.0 / c)  # below 0.5 everywhere: all unassigned
        y = rng.integers(0, c - 1, size=(h, w)).astype(np.uint8)
        y[rng.random((h, w)) < 0.25] = IGNORE_INDEX
        probs.append(p.astype(np.float32))
        labels.append(y)
    return probs, labels


@pytest.mark.parametrize("threshold", [0.0, 0.5, 0.7])
def test_metric_matches_independent_computation(threshold):
    probs, labels = random_case()
    c = probs[0].shape[0]
    matrix = ConfusionMatrix(c, threshold=threshold)
    for p, y in zip(probs, labels, strict=True):  # streamed one image at a time
        matrix.update(torch.from_numpy(p)[None], torch.from_numpy(y)[None].long())
    iou, unassigned, labelled = reference_iou(probs, labels, c, threshold)
    np.testing.assert_allclose(matrix.iou(), iou, rtol=1e-12, equal_nan=True)
    assert np.isnan(matrix.iou()[c - 1])  # the empty class is null ...
    assert matrix.miou() == pytest.approx(np.nanmean(iou))  # ... and left out of the mean
    assert matrix.unassigned_fraction() == pytest.approx(unassigned)
    assert matrix.pixels == labelled
    if threshold > 0:
        assert unassigned > 0


def test_metric_matches_torchmetrics_at_threshold_zero():
    torchmetrics = pytest.importorskip("torchmetrics")
    probs, labels = random_case(seed=3)
    c = probs[0].shape[0]
    reference = torchmetrics.classification.MulticlassJaccardIndex(
        num_classes=c, ignore_index=IGNORE_INDEX, average="none"
    )
    matrix = ConfusionMatrix(c, threshold=0.0)
    for p, y in zip(probs, labels, strict=True):
        pt, yt = torch.from_numpy(p)[None], torch.from_numpy(y)[None].long()
        matrix.update(pt, yt)
        reference.update(pt.argmax(1), yt)
    theirs = reference.compute().numpy() * 100
    ours = matrix.iou()
    defined = ~np.isnan(ours)
    assert defined.sum() == c - 1
    np.testing.assert_allclose(ours[defined], theirs[defined], rtol=1e-5)


def _write_predictions(folder: Path, dataset: Path, make) -> None:
    """``folder/<id>.npy`` = make(label) float32 (C, H, W) for every test sample."""
    data = read_dataset(dataset)
    folder.mkdir(parents=True)
    for sample in data.samples("test"):
        np.save(folder / f"{sample.id}.npy", make(data.read_label(sample)).astype(np.float32))


def test_eval_predictions_metrics_json_per_design(tmp_path):
    """Random probabilities through ``fewshot eval --predictions``.

    metrics.json has exactly the schema of docs/evaluation.md and the values of the independent
    computation.
    """
    dataset = make_dataset(tmp_path / "data", count=3)
    rng = np.random.default_rng(1)
    store: dict[int, np.ndarray] = {}

    def make(label):
        p = softmax(rng.normal(0, 1.5, size=(6, *label.shape)))
        store[len(store)] = (p.astype(np.float32), label)
        return p

    _write_predictions(tmp_path / "pred", dataset, make)
    result = run_cli("eval", "--predictions", tmp_path / "pred", dataset, "--out", tmp_path / "r")
    assert result.code == 0, result.stderr
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert set(metrics) == METRICS_KEYS
    assert metrics["ontology"] == "offroad6" and metrics["threshold"] == 0.5
    assert metrics["classes"] == ["ground", "grass", "vegetation", "obstacle", "water", "sky"]
    assert list(metrics["iou"]) == metrics["classes"]
    assert isinstance(metrics["pixels"], int)
    probs = [v[0] for v in store.values()]
    labels = [v[1] for v in store.values()]
    iou, unassigned, labelled = reference_iou(probs, labels, 6, 0.5)
    for name, value in zip(metrics["classes"], iou, strict=True):
        assert (metrics["iou"][name] is None) == bool(np.isnan(value))
        if not np.isnan(value):
            assert metrics["iou"][name] == pytest.approx(value)
    assert metrics["miou"] == pytest.approx(np.nanmean(iou))
    assert metrics["pixels"] == labelled
    assert metrics["unassigned_fraction"] == pytest.approx(unassigned)
    for name in ("per_class.csv", "table.md", "per_image.csv", "confusion.png"):
        assert (tmp_path / "r" / name).is_file()


def test_threshold_zero_and_half_differ_where_they_should(tmp_path):
    """Hand-made case.

    Every labelled pixel's argmax is its true class, but in the bottom half of each image only
    with p = 0.4. At threshold 0 every class is 100% IoU; at 0.5 the low-confidence pixels
    become false negatives only (no false positives).
    """
    dataset = make_dataset(tmp_path / "data", count=2, ignore_share=0.1)

    def make(label):
        h, w = label.shape
        p = np.full((6, h, w), 0.1)
        truth = np.where(label == IGNORE_INDEX, 0, label)
        np.put_along_axis(p, truth[None].astype(np.int64), 0.9, axis=0)
        low = np.zeros((h, w), bool)
        low[h // 2 :] = True
        # 0.4 for the true class, 0.12 for the five others: still the argmax, below 0.5.
        p[:, low] = 0.12
        p[truth[low], np.nonzero(low)[0], np.nonzero(low)[1]] = 0.4
        return p

    _write_predictions(tmp_path / "pred", dataset, make)
    runs = {}
    for threshold in ("0", "0.5"):
        out = tmp_path / f"r{threshold}"
        result = run_cli(
            "eval",
            "--predictions",
            tmp_path / "pred",
            dataset,
            "--out",
            out,
            "--threshold",
            threshold,
            "--samples",
            "0",
        )
        assert result.code == 0, result.stderr
        runs[threshold] = json.loads((out / "metrics.json").read_text())
    data = read_dataset(dataset)
    labels = [data.read_label(s) for s in data.samples("test")]
    low_share = sum(
        ((y != 255) & (np.arange(y.shape[0])[:, None] >= y.shape[0] // 2)).sum() for y in labels
    ) / sum((y != 255).sum() for y in labels)
    present = {c for y in labels for c in np.unique(y) if c != 255}
    zero, half = runs["0"], runs["0.5"]
    assert zero["unassigned_fraction"] == 0.0
    assert half["unassigned_fraction"] == pytest.approx(low_share)
    for index, name in enumerate(zero["classes"]):
        if index not in present:
            assert zero["iou"][name] is None and half["iou"][name] is None
            continue
        assert zero["iou"][name] == pytest.approx(100.0)
        # TP / (TP + FN): the share of the class's pixels in the top half (no FP arise).
        top = sum(
            ((y == index) & (np.arange(y.shape[0])[:, None] < y.shape[0] // 2)).sum()
            for y in labels
        )
        total = sum((y == index).sum() for y in labels)
        assert half["iou"][name] == pytest.approx(100.0 * top / total)
    assert half["miou"] < zero["miou"]
    assert zero["pixels"] == half["pixels"]


@pytest.mark.slow
def test_eval_checkpoint_on_generated_dataset_writes_everything(tmp_path):
    """A tiny checkpoint on a generated dataset.

    Every report file, and the same numbers as scoring the model's own float32 probabilities
    through --predictions.
    """
    from fewshot_seg.formats.images import read_rgb
    from fewshot_seg.model import load_model

    dataset = make_dataset(tmp_path / "data", count=5)
    checkpoint = make_checkpoint(tmp_path / "ckpt" / "model.safetensors")
    out = tmp_path / "report"
    result = run_cli(
        "eval", checkpoint, dataset, "--out", out, "--samples", "3", "--threshold", "0.3"
    )
    assert result.code == 0, result.stderr
    assert "mIoU" in result.stdout
    for name in ("metrics.json", "per_class.csv", "table.md", "per_image.csv", "confusion.png"):
        assert (out / name).stat().st_size > 0
    pictures = sorted((out / "samples").glob("*.png"))
    assert [p.stem for p in pictures] == ["img00", "img02", "img04"]  # spread over the set
    import pandas as pd

    per_image = pd.read_csv(out / "per_image.csv")
    assert list(per_image["id"]) == [f"img{i:02d}" for i in range(5)]
    per_class = pd.read_csv(out / "per_class.csv")
    metrics = json.loads((out / "metrics.json").read_text())
    assert per_class["labelled_pixels"].sum() == metrics["pixels"] == per_image["pixels"].sum()
    table = (out / "table.md").read_text()
    assert table.startswith("| Out-of-biome samples | In-biome samples | ground |")

    model = load_model(checkpoint)
    data = read_dataset(dataset)

    def make_from_model(sample):
        rgb = torch.from_numpy(read_rgb(sample.image)).permute(2, 0, 1).float()[None]
        x = (rgb / 255 - 0.5) / 0.5
        with torch.no_grad():
            return torch.softmax(model(x), 1)[0].numpy()

    (tmp_path / "pred").mkdir()
    for sample in data.samples("test"):
        np.save(tmp_path / "pred" / f"{sample.id}.npy", make_from_model(sample))
    again = run_cli(
        "eval",
        "--predictions",
        tmp_path / "pred",
        dataset,
        "--out",
        tmp_path / "again",
        "--threshold",
        "0.3",
    )
    assert again.code == 0, again.stderr
    other = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert other["pixels"] == metrics["pixels"]
    assert other["miou"] == pytest.approx(metrics["miou"], abs=0.05)
    assert other["unassigned_fraction"] == pytest.approx(metrics["unassigned_fraction"], abs=1e-3)


@pytest.mark.slow
def test_eval_slide_and_scale_modes(tmp_path):
    """Sliding windows as large as the image equal whole-image inference.

    A --scale to the stored size changes nothing; a smaller --scale still scores at the label's
    size.
    """
    dataset = make_dataset(tmp_path / "data", count=2, size=(24, 40))
    checkpoint = make_checkpoint(tmp_path / "m.safetensors")
    outs = {}
    for name, extra in {
        "whole": [],
        "slide_big": ["--mode", "slide", "--window", "64", "--stride", "48"],
        "scale_same": ["--scale", "40x24"],
        "slide_small": ["--mode", "slide", "--window", "16", "--stride", "8"],
        "scale_half": ["--scale", "20x12"],
    }.items():
        result = run_cli(
            "eval",
            checkpoint,
            dataset,
            "--out",
            tmp_path / name,
            "--samples",
            "0",
            "--threshold",
            "0",
            *extra,
        )
        assert result.code == 0, result.stderr
        outs[name] = json.loads((tmp_path / name / "metrics.json").read_text())
    assert outs["scale_same"].pop("scale") == [40, 24] and outs["whole"].pop("scale") is None
    outs["slide_big"].pop("scale")
    assert outs["slide_big"] == outs["whole"] == outs["scale_same"]
    assert outs["slide_small"]["pixels"] == outs["scale_half"]["pixels"] == outs["whole"]["pixels"]
    assert outs["slide_small"]["iou"] != outs["whole"]["iou"]  # the windows did change it


@pytest.mark.slow
def test_eval_real_ycor_samples(tmp_path, ycor_root):
    """Four YCOR test samples remapped to offroad6 (hood rows cropped).

    Scored with a tiny checkpoint at a reduced inference scale: every file, pictures at the
    right size.
    """
    from PIL import Image

    from fewshot_seg.labels.remap import RemapOptions, remap_dataset

    dataset = tmp_path / "ycor"
    remap_dataset(
        "yamaha",
        ycor_root,
        dataset,
        options=RemapOptions(sample=4, keep_splits=("test",), crop_bottom=32, workers=1),
    )
    checkpoint = make_checkpoint(tmp_path / "m.safetensors")
    out = tmp_path / "report"
    result = run_cli(
        "eval",
        checkpoint,
        dataset,
        "--out",
        out,
        "--scale",
        "256x128",
        "--samples",
        "2",
        "--threshold",
        "0.2",
    )
    assert result.code == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    data = read_dataset(dataset)
    labels = [data.read_label(s) for s in data.samples("test")]
    assert labels[0].shape == (512, 1024)
    assert metrics["pixels"] == sum(int((y != 255).sum()) for y in labels)
    pictures = sorted((out / "samples").glob("*.png"))
    assert len(pictures) == 2
    with Image.open(pictures[0]) as picture:
        width, height = picture.size
    assert width == 1280 and height > 2 * 320  # 2 x 2 panels of 640 x 320 and a legend
    assert (out / "confusion.png").stat().st_size > 0


# ----------------------------------------------------------------------------- bad input


@pytest.fixture
def small(tmp_path):
    dataset = make_dataset(tmp_path / "data", count=2)
    pred = tmp_path / "pred"
    _write_predictions(pred, dataset, lambda y: np.full((6, *y.shape), 1 / 6))
    return dataset, pred


def test_bad_predictions_are_one_line_errors(tmp_path, small):
    dataset, pred = small
    (pred / "img01.npy").unlink()
    result = run_cli("eval", "--predictions", pred, dataset, "--out", tmp_path / "o")
    assert_one_line_error(result, "img01.npy", "no such file")
    assert not (tmp_path / "o").exists()  # nothing half-written
    np.save(pred / "img01.npy", np.zeros((5, 3, 3), np.float32))
    result = run_cli("eval", "--predictions", pred, dataset, "--out", tmp_path / "o")
    assert_one_line_error(result, "img01.npy", "shape (5, 3, 3)", "(6, 40, 56)")
    np.save(pred / "img01.npy", np.zeros((6, 40, 56), np.int32))
    result = run_cli("eval", "--predictions", pred, dataset, "--out", tmp_path / "o")
    assert_one_line_error(result, "img01.npy", "must be float")
    (pred / "img01.npy").write_bytes(b"not numpy")
    result = run_cli("eval", "--predictions", pred, dataset, "--out", tmp_path / "o")
    assert_one_line_error(result, "img01.npy", "not a readable .npy")
    assert not (tmp_path / "o").exists()


def test_bad_eval_arguments_are_one_line_errors(tmp_path, small):
    dataset, pred = small
    out = tmp_path / "o"
    cases = [
        (["eval", dataset, "--out", out], ["CHECKPOINT DATASET"]),
        (["eval", "--predictions", pred, pred, dataset, "--out", out], ["only DATASET"]),
        (
            ["eval", "--predictions", pred, dataset, "--out", out, "--threshold", "1.5"],
            ["--threshold", "0..1"],
        ),
        (["eval", "--predictions", pred, dataset, "--out", out, "--scale", "big"], ["--scale"]),
        (["eval", "--predictions", pred, dataset, "--out", out, "--mode", "tiles"], ["--mode"]),
        (["eval", "--predictions", pred, dataset, "--out", out, "--stride", "600"], ["--stride"]),
        (
            ["eval", "--predictions", pred, dataset, "--out", out, "--split", "val"],
            ["manifest.csv", "no labelled samples in split 'val'"],
        ),
        (
            ["eval", "--predictions", tmp_path / "nowhere", dataset, "--out", out],
            ["nowhere", "no such predictions folder"],
        ),
        (
            ["eval", tmp_path / "missing.safetensors", dataset, "--out", out],
            ["missing.safetensors"],
        ),
    ]
    for args, fragments in cases:
        assert_one_line_error(run_cli(*args), *fragments)
    assert run_cli("eval", "--predictions", pred, dataset, "--out", out).code == 0
    result = run_cli("eval", "--predictions", pred, dataset, "--out", out)
    assert_one_line_error(result, str(out), "already exists")
    assert run_cli("eval", "--predictions", pred, dataset, "--out", out, "--overwrite").code == 0


def test_checkpoint_of_other_classes_is_rejected(tmp_path):
    from fewshot_seg.model import save_checkpoint
    from tests.support.evaluate import tiny_model

    dataset = make_dataset(tmp_path / "data", count=1)
    path = save_checkpoint(tiny_model(n_cls=4), tmp_path / "four.safetensors")
    result = run_cli("eval", path, dataset, "--out", tmp_path / "o")
    assert_one_line_error(result, "four.safetensors", "4 classes", "offroad6 has 6")


def test_sliding_windows_cover_the_image_and_stitch_exactly():
    """Windows end on the border and cover every pixel.

    With a per-pixel model, averaging the windows' logits must give exactly the whole-image
    logits.
    """
    from fewshot_seg.evaluate.inference import InferenceOptions, Predictor, window_boxes

    boxes = window_boxes(37, 53, window=16, stride=10)
    covered = np.zeros((37, 53), int)
    for top, left in boxes:
        covered[top : top + 16, left : left + 16] += 1
    assert covered.min() >= 1
    assert max(t for t, _ in boxes) == 37 - 16 and max(left for _, left in boxes) == 53 - 16
    assert window_boxes(8, 8, window=16, stride=10) == [(0, 0)]

    torch.manual_seed(0)
    pointwise = torch.nn.Conv2d(3, 6, kernel_size=1)
    image = torch.randint(0, 256, (3, 37, 53), dtype=torch.uint8)
    whole = Predictor(pointwise, InferenceOptions(device="cpu")).logits(image[None])
    slide = Predictor(
        pointwise, InferenceOptions(mode="slide", window=16, stride=10, batch=4, device="cpu")
    ).logits(image[None])
    torch.testing.assert_close(slide, whole, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_limit_scores_only_the_first_n_samples(tmp_path):
    """`eval --limit N`: the first N samples of the split, no more (the per-image table says which).

    The same N images scored alone give the same metrics.
    """
    import pandas as pd

    data = make_dataset(tmp_path / "data", count=4)
    checkpoint = make_checkpoint(tmp_path / "model.safetensors")
    result = run_cli("eval", checkpoint, data, "--out", tmp_path / "two", "--limit", "2")
    assert result.code == 0, result.stderr
    assert "(2 samples, " in result.stdout
    per_image = pd.read_csv(tmp_path / "two" / "per_image.csv")
    assert list(per_image["id"]) == ["img00", "img01"]
    alone = make_dataset(tmp_path / "alone", count=2)  # the same seed: the same two images
    assert run_cli("eval", checkpoint, alone, "--out", tmp_path / "ref").code == 0
    two = json.loads((tmp_path / "two" / "metrics.json").read_text())
    ref = json.loads((tmp_path / "ref" / "metrics.json").read_text())
    assert two == ref
    assert_one_line_error(
        run_cli("eval", checkpoint, data, "--out", tmp_path / "zero", "--limit", "0"),
        "--limit",
        "must be >= 1",
    )


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("warning: ")]


def test_eval_warns_when_the_model_learned_little(tmp_path):
    """Issue 31 item 4: on main a model that learned nothing was reported without a word.

    An untrained model leaves most labelled pixels below the 0.5 rule and predicts no class:
    one `warning: <checkpoint>: <what>` line each, with what usually helps and how long its
    run trained.
    """
    dataset = make_dataset(tmp_path / "data", count=2)
    checkpoint = make_checkpoint(tmp_path / "run" / "checkpoints" / "best.safetensors")
    (tmp_path / "run" / "metrics.csv").write_text("epoch,val_miou\n1,3.0\n2,4.0\n")
    result = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "r")
    assert result.code == 0, result.stderr
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["unassigned_fraction"] > 0.5  # an untrained model is unsure everywhere
    unassigned, never = _warnings(result.stderr)
    share = round(100 * metrics["unassigned_fraction"])
    assert unassigned.startswith(f"warning: {checkpoint}: {share}% of the labelled pixels are "
                                 "unassigned (below p >= 0.5)")  # fmt: skip
    per_class = pd.read_csv(tmp_path / "r" / "per_class.csv")
    missed = per_class[(per_class["labelled_pixels"] > 0) & (per_class["predicted_pixels"] == 0)]
    assert len(missed)  # an untrained model misses some classes entirely
    assert never.startswith(f"warning: {checkpoint}: {', '.join(missed['class'])} never predicted")
    for line in (unassigned, never):
        assert "a model trained longer usually does better (this run trained 2 epochs" in line
    # Plain argmax assigns every pixel: only the classes it never picks are left to say.
    argmax = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "a", "--threshold", "0")
    assert argmax.code == 0 and not any("unassigned" in w for w in _warnings(argmax.stderr))


def test_eval_of_a_model_that_predicts_well_says_nothing_more(tmp_path):
    dataset = make_dataset(tmp_path / "data", count=2)

    def one_hot(label):
        probs = np.zeros((6, *label.shape), np.float32)
        for c in range(6):
            probs[c][label == c] = 1.0
        probs[0][label == IGNORE_INDEX] = 1.0
        return probs

    _write_predictions(tmp_path / "pred", dataset, one_hot)
    result = run_cli("eval", "--predictions", tmp_path / "pred", dataset, "--out", tmp_path / "r")
    assert result.code == 0 and result.stderr == "", result.stderr
