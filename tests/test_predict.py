"""`fewshot predict`.

Class PNGs with the confidence rule, float16 probabilities, overlays, batching, folders, and the
round trip into `fewshot eval --predictions`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.images import read_label, read_rgb, write_rgb
from tests.support.evaluate import make_checkpoint, make_dataset
from tests.support.ties import assert_argmax_equal, assert_threshold_equal


def model_probabilities(checkpoint, image_path) -> np.ndarray:
    """(C, H, W) softmax of the checkpoint's logits, computed directly."""
    from fewshot_seg.model import load_model

    model = load_model(checkpoint)
    rgb = torch.from_numpy(read_rgb(image_path)).permute(2, 0, 1).float()[None]
    with torch.no_grad():
        return torch.softmax(model((rgb / 255 - 0.5) / 0.5), 1)[0].numpy()


@pytest.fixture
def setup(tmp_path):
    dataset = make_dataset(tmp_path / "data", count=3)
    checkpoint = make_checkpoint(tmp_path / "m.safetensors")
    return dataset, checkpoint


def test_predict_writes_thresholded_classes_probs_and_overlays(tmp_path, setup):
    dataset, checkpoint = setup
    out = tmp_path / "pred"
    threshold = 0.3
    result = run_cli(
        "predict",
        checkpoint,
        dataset / "images",
        "--out",
        out,
        "--save-probs",
        "--overlay",
        "--threshold",
        str(threshold),
    )
    assert result.code == 0, result.stderr
    assert "3 images" in result.stdout
    for i in range(3):
        image = dataset / "images" / f"img{i:02d}.png"
        expected = model_probabilities(checkpoint, image)
        probs = np.load(out / f"img{i:02d}.npy")
        assert probs.dtype == np.float16 and probs.shape == expected.shape
        np.testing.assert_allclose(probs.astype(np.float32), expected, atol=2e-3)
        classes = read_label(out / f"img{i:02d}.png")
        # The classes come from the float32 probabilities the float16 ones were rounded from
        # (by at most 2**-12 below 1): those agree with expected within 2e-3 + 2**-12, and a
        # decision closer than that to its edge is rounding. This tiny random network is
        # unsure: up to 2.8 % of an image's pixels (img01) are such near-ties, above the
        # default 1 % share allowed.
        tol, ties = 2e-3 + 2**-12, 0.05
        best = expected.max(0)
        assert_threshold_equal(
            classes != 255, best, threshold=threshold, tol=tol, max_tie_share=ties
        )
        sure = best >= threshold + tol  # confident whatever the rounding: a class, not 255
        assert_argmax_equal(classes[sure], expected[:, sure], axis=0, tol=tol, max_tie_share=ties)
        confident = best >= threshold
        assert ((~confident).any() and confident.any()) or i > 0
        picture = read_rgb(out / f"img{i:02d}_overlay.png")
        # The overlay, pixel for pixel on the image, then the class legend under it.
        height, width = classes.shape
        assert picture.shape[0] > height and picture.shape[1] >= width
        overlay, legend = picture[:height, :width], picture[height:]
        for colour in load_ontology("offroad6").colors:  # a swatch of every class
            assert (legend == colour).all(-1).sum() >= 100, colour
        # Unassigned pixels are magenta or darkened, never left as the image.
        magenta = (overlay == (255, 0, 255)).all(-1)
        assert magenta[classes == 255].mean() > 0.3
        assert not magenta[classes != 255].any()


def test_batching_gives_the_same_outputs(tmp_path, setup):
    dataset, checkpoint = setup
    for batch in ("1", "3"):
        result = run_cli(
            "predict",
            checkpoint,
            dataset / "images",
            "--out",
            tmp_path / batch,
            "--batch",
            batch,
            "--save-probs",
        )
        assert result.code == 0, result.stderr
    for i in range(3):
        a = np.load(tmp_path / "1" / f"img{i:02d}.npy").astype(np.float32)
        b = np.load(tmp_path / "3" / f"img{i:02d}.npy").astype(np.float32)
        np.testing.assert_allclose(a, b, atol=1e-3)


@pytest.mark.slow
def test_predict_then_eval_predictions_round_trip(tmp_path, setup):
    """Saved float16 probabilities score like the checkpoint itself (ids are the stems)."""
    dataset, checkpoint = setup
    assert (
        run_cli(
            "predict", checkpoint, dataset / "images", "--out", tmp_path / "p", "--save-probs"
        ).code
        == 0
    )
    a = run_cli(
        "eval",
        "--predictions",
        tmp_path / "p",
        dataset,
        "--out",
        tmp_path / "a",
        "--threshold",
        "0",
    )
    b = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "b", "--threshold", "0")
    assert a.code == 0 and b.code == 0, (a.stderr, b.stderr)
    ma = json.loads((tmp_path / "a" / "metrics.json").read_text())
    mb = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert ma["pixels"] == mb["pixels"]
    assert ma["miou"] == pytest.approx(mb["miou"], abs=0.5)


def test_folders_keep_relative_paths_and_sizes_mix(tmp_path, setup):
    _, checkpoint = setup
    folder = tmp_path / "photos"
    (folder / "day").mkdir(parents=True)
    rng = np.random.default_rng(0)
    write_rgb(folder / "day" / "a.jpg", rng.integers(0, 255, (30, 44, 3), dtype=np.uint8))
    write_rgb(folder / "b.png", rng.integers(0, 255, (17, 23, 3), dtype=np.uint8))
    single = tmp_path / "c.png"
    write_rgb(single, rng.integers(0, 255, (30, 44, 3), dtype=np.uint8))
    result = run_cli("predict", checkpoint, folder, single, "--out", tmp_path / "o", "--batch", "4")
    assert result.code == 0, result.stderr
    assert read_label(tmp_path / "o" / "day" / "a.png").shape == (30, 44)
    assert read_label(tmp_path / "o" / "b.png").shape == (17, 23)
    assert read_label(tmp_path / "o" / "c.png").shape == (30, 44)


def test_bad_predict_input_is_one_line_error(tmp_path, setup):
    dataset, checkpoint = setup
    out = tmp_path / "o"
    result = run_cli("predict", checkpoint, tmp_path / "nothing.jpg", "--out", out)
    assert_one_line_error(result, "nothing.jpg", "no such file or folder")
    (tmp_path / "notes.txt").write_text("x")
    assert_one_line_error(
        run_cli("predict", checkpoint, tmp_path / "notes.txt", "--out", out),
        "notes.txt",
        "not an image file",
    )
    (tmp_path / "empty").mkdir()
    assert_one_line_error(
        run_cli("predict", checkpoint, tmp_path / "empty", "--out", out), "empty", "no images"
    )
    image = dataset / "images" / "img00.png"
    assert_one_line_error(
        run_cli("predict", checkpoint, image, image, "--out", out), "same output name"
    )
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8 not a jpeg")
    assert_one_line_error(
        run_cli("predict", checkpoint, broken, "--out", out), "broken.jpg", "not a readable image"
    )
    assert not out.exists()
    assert_one_line_error(
        run_cli("predict", checkpoint, image, "--out", out, "--batch", "0"), "--batch"
    )
