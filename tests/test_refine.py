"""The guided-filter refinement of a model's probabilities (``--refine guided``).

The filter (``fewshot_seg.evaluate.refine.guided_filter``, this project's own, for speed) is
checked against two peers' implementations of He et al.'s colour guided filter, through
fixtures made with their own code in separate venvs (``tests/fixtures/guided_filter/``):
kornia's ``guided_blur`` (``make_kornia_fixture.py``) at the settings the demo uses, borders
included, and OpenCV's ``cv2.ximgproc.guidedFilter`` (``make_fixture.py``, opencv-contrib)
away from the border, where OpenCV pads its box means another way (its first and last
2 x radius rows and columns differ by up to 0.005). At eps <= 1e-3 OpenCV's colour filter
departs from the paper's equations (by 0.2 in the interior, measured against a float64
implementation of them, which kornia's equals to 1e-13), so its fixture is at eps 1e-2 to
3e-2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.evaluate.inference import InferenceOptions, Predictor
from fewshot_seg.evaluate.refine import (
    GuidedRefinement,
    guided_filter,
    refine_probabilities,
    refinement,
)
from fewshot_seg.formats.images import read_rgb
from fewshot_seg.model import load_model
from tests.support.evaluate import make_checkpoint, make_dataset
from tests.support.world import write_synthetic_log

FIXTURE = Path(__file__).parent / "fixtures" / "guided_filter" / "guided.npz"


KORNIA = FIXTURE.with_name("guided_kornia.npz")


def _cases(fixture: Path = FIXTURE):
    with np.load(fixture) as data:
        for index, (radius, eps) in enumerate(data["settings"]):
            yield (
                data[f"guide_{index}"],
                data[f"input_{index}"],
                data[f"output_{index}"],
                int(radius),
                float(eps),
            )


def _refine(guide: np.ndarray, probs: np.ndarray, radius: int, eps: float) -> np.ndarray:
    out = refine_probabilities(
        torch.from_numpy(probs)[None],
        torch.from_numpy(guide).permute(2, 0, 1)[None],
        radius=radius,
        eps=eps,
    )
    return out[0].numpy()


def test_the_filter_is_opencvs_guided_filter_away_from_the_border():
    for guide, probs, expected, radius, eps in _cases():
        inner = (slice(None), slice(2 * radius, -2 * radius), slice(2 * radius, -2 * radius))
        # OpenCV's output is the filter alone; ours is then clipped and divided by its sum.
        reference = np.clip(expected, 0, None)
        reference /= reference.sum(0, keepdims=True)
        out = _refine(guide, probs, radius, eps)
        np.testing.assert_allclose(out[inner], reference[inner], atol=1e-5)
        # Negative control: a window one pixel narrower is not OpenCV's radius.
        narrower = _refine(guide, probs, radius - 1, eps)
        assert np.abs(narrower[inner] - reference[inner]).max() > 1e-3


def test_the_filter_is_kornias_guided_filter_everywhere():
    for guide, probs, expected, radius, eps in _cases(KORNIA):
        colours = guide.astype(np.float32) / 255.0
        out = guided_filter(
            colours, np.ascontiguousarray(probs.transpose(1, 2, 0)), radius=radius, eps=eps
        )
        np.testing.assert_allclose(out.transpose(2, 0, 1), expected, atol=2e-5)
    with np.load(KORNIA) as data:
        assert str(data["kornia_version"]) == "0.9.2" and data["settings"][0].tolist() == [4, 1e-4]


def test_the_refined_boundary_moves_onto_the_images_edge():
    """The fixture's model puts the class boundary at column 23.0; the image's edge is at 26."""
    guide, probs, _, _, _ = next(_cases())
    rows = slice(0, 20)  # above the ramp: flat colours (and noise) either side of the edge
    before = (probs.argmax(0)[rows] == 1).argmax(1)  # first column of class 1, per row
    refined = _refine(guide, probs, 4, GuidedRefinement().eps).argmax(0)[rows]
    after = (refined == 1).argmax(1)
    assert (before == 24).all()  # two columns of ground taken (column 23 itself is a tie)
    assert (np.abs(after - 26) <= 1).mean() >= 0.9 and np.abs(after - 26).mean() < 1.0
    assert (refined[:, 26:] == 1).all()  # nothing lost beyond the edge


def test_refined_probabilities_are_probabilities_and_the_input_is_kept():
    rng = np.random.default_rng(0)
    probs = torch.softmax(torch.from_numpy(rng.normal(size=(2, 5, 30, 41)).astype(np.float32)), 1)
    guide = torch.from_numpy(rng.integers(0, 256, (2, 3, 30, 41), dtype=np.uint8))
    before = probs.clone()
    out = refine_probabilities(probs, guide, radius=4, eps=1e-4)
    assert out.shape == probs.shape and out.dtype == torch.float32
    assert (out >= 0).all() and torch.allclose(out.sum(1), torch.ones(2, 30, 41), atol=1e-5)
    assert torch.equal(probs, before)
    # A window wider than the image is the whole image, not an error.
    tiny = refine_probabilities(probs[:, :, :3, :3], guide[:, :, :3, :3], radius=8, eps=1e-4)
    assert torch.allclose(tiny.sum(1), torch.ones(2, 3, 3), atol=1e-5)
    with pytest.raises(ValueError, match="does not fit"):
        refine_probabilities(probs, guide[:, :, :10], radius=4, eps=1e-4)


def test_the_window_is_one_patch_of_the_models_grid_at_the_outputs_size():
    settings = GuidedRefinement()
    assert settings.radius(8, 320, 160) == 4  # the demo: 8 px patches at 2x, scored at 1x
    assert settings.radius(8, 320, 320) == 8
    assert settings.radius(16, 1024, 1024) == 16
    assert GuidedRefinement(radius_patches=0.5).radius(16, 512, 1024) == 16
    assert settings.radius(8, 800, 100) == 1  # never below one pixel
    assert refinement("none") is None and refinement("guided") == settings
    with pytest.raises(ValueError, match="unknown refinement 'crf'"):
        refinement("crf")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("refine")
    return {
        "dataset": make_dataset(root / "data", count=3),
        "checkpoint": make_checkpoint(root / "ckpt" / "best.safetensors"),
    }


def test_the_predictor_guides_by_the_image_as_stored(setup):
    """With a scale, the guide is the stored image, not the one resized for the model."""
    model = load_model(setup["checkpoint"])
    images = sorted((setup["dataset"] / "images").glob("*.png"))
    scale = (32, 24)
    plain = Predictor(model, InferenceOptions(scale=scale))
    refined = Predictor(model, InferenceOptions(scale=scale, refine=GuidedRefinement()))
    for path, probs in refined.stream(images, read_rgb):
        rgb = read_rgb(path)
        raw = plain.probabilities(plain.prepare(rgb)[None], rgb.shape[:2])
        guide = torch.from_numpy(rgb.transpose(2, 0, 1).copy())[None]
        radius = GuidedRefinement().radius(8, scale[0], rgb.shape[1])  # 8 px patches: 14 px
        expected = refine_probabilities(raw, guide, radius=radius, eps=GuidedRefinement().eps)[0]
        torch.testing.assert_close(probs, expected, atol=1e-6, rtol=0)
        assert (probs - raw[0]).abs().max() > 1e-3  # refinement changed something


def test_eval_and_predict_refine_when_asked_and_record_it(setup, tmp_path):
    dataset, checkpoint = setup["dataset"], setup["checkpoint"]
    plain = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "plain")
    refined = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "refined",
                      "--refine", "guided")  # fmt: skip
    assert plain.code == 0 and refined.code == 0, refined.stderr
    metrics = json.loads((tmp_path / "refined" / "metrics.json").read_text())
    assert metrics["refine"] == {"eps": 1e-4, "radius_patches": 1.0}
    before = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert before["refine"] is None and before["iou"] != metrics["iou"]
    result = run_cli("predict", checkpoint, dataset / "images", "--out", tmp_path / "pred",
                     "--refine", "guided", "--save-probs")  # fmt: skip
    assert result.code == 0, result.stderr
    saved = np.load(sorted((tmp_path / "pred").glob("*.npy"))[0]).astype(np.float32)
    assert np.allclose(saved.sum(0), 1, atol=2e-3)
    bad = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "bad", "--refine", "crf")
    assert_one_line_error(bad, "--refine", "unknown refinement 'crf'")
    assert not (tmp_path / "bad").exists()


def test_the_map_refines_at_the_images_size_and_map_eval_follows(setup, tmp_path):
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    checkpoint = setup["checkpoint"]
    maps = {}
    for name, extra in (("plain", ()), ("refined", ("--refine", "guided"))):
        result = run_cli("map", log, "--out", tmp_path / name, "--checkpoint", checkpoint,
                         "--scale", "40x32", *extra)  # fmt: skip
        assert result.code == 0, result.stderr
        maps[name] = yaml.safe_load((tmp_path / name / "map.yaml").read_text())
    assert maps["plain"]["refine"] is None
    assert maps["refined"]["refine"] == {"eps": 1e-4, "radius_patches": 1.0}
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.mapping.map_eval_lidar import semantics_source

    opened = LogFolder(log)
    plain = semantics_source(opened, maps["plain"], 6)
    refined = semantics_source(opened, maps["refined"], 6)
    assert plain.refine is None and refined.refine == GuidedRefinement()
    camera = next(iter(opened.cameras))
    stamp = opened.cameras[camera].stamps[0]
    raw, better = plain.get(camera, stamp), refined.get(camera, stamp)
    height, width = read_rgb(opened.cameras[camera].files[stamp]).shape[:2]
    assert raw.shape[1:] == (32, 40)  # the model's size
    assert better.shape[1:] == (height, width)  # refined at the image's own size
    assert np.allclose(better.astype(np.float32).sum(0), 1, atol=2e-3)
    bad = run_cli("map", log, "--out", tmp_path / "bad", "--refine", "guided")
    assert_one_line_error(bad, "--refine", "give a checkpoint")
    # map-eval's replay (hazard response, reverse) rebuilds each map as it was made.
    from fewshot_seg.formats import map_folder
    from fewshot_seg.mapping.map_voxels import rebuild_map

    columns = ["ix", "iy", "iz", "class"]
    for name in ("plain", "refined"):
        made = map_folder.read_voxels(tmp_path / name, columns=columns)
        rebuilt = rebuild_map(log, maps[name], method="range")
        key = columns[:3]
        merged = made.merge(rebuilt, on=key, suffixes=("_made", "_rebuilt"))
        assert len(merged) == len(made) == len(rebuilt), name
        assert (merged["class_made"] == merged["class_rebuilt"]).all(), name
    plain = map_folder.read_voxels(tmp_path / "plain", columns=columns)
    refined = map_folder.read_voxels(tmp_path / "refined", columns=columns)
    both = plain.merge(refined, on=columns[:3])
    assert (both["class_x"] != both["class_y"]).any()  # so the check above can tell them apart
