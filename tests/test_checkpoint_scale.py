"""Issue 31 item 2: a checkpoint knows the scale it was trained and validated at.

`fewshot train` records both in the checkpoint; `eval`, `predict`, `map --checkpoint` and
`select` resize the images to the validation one by default and say so, `--scale` overrides,
and a checkpoint written before the scale was recorded runs at the images' own size as before.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import assert_one_line_error, run_cli
from safetensors import safe_open

from fewshot_seg.formats.images import read_label
from fewshot_seg.model import CheckpointScale, checkpoint_scale, load_model
from tests.support.evaluate import make_checkpoint, make_dataset
from tests.support.world import write_synthetic_log

#: Smaller than the test images (56x40, the log's 80x60), multiples of the tiny model's patch.
VALIDATED = (32, 24)
SCALE = CheckpointScale(train=(48, 32), validation=VALIDATED)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("scale")
    dataset = make_dataset(root / "data", count=3)
    return {
        "dataset": dataset,
        "new": make_checkpoint(root / "new" / "best.safetensors", scale=SCALE),
        "old": make_checkpoint(root / "old" / "best.safetensors"),  # no scale recorded
    }


def _notice(stderr: str) -> list[str]:
    return [
        line for line in stderr.splitlines() if "the size this checkpoint was validated" in line
    ]


def test_the_checkpoint_records_its_scale_and_loads_it(setup):
    path = setup["new"]
    document = yaml.safe_load(path.with_suffix(".yaml").read_text())
    assert document["scale"] == {"train": [48, 32], "validation": [32, 24]}
    with safe_open(str(path), framework="pt") as handle:  # the file alone carries it too
        assert json.loads(handle.metadata()["fewshot"])["scale"] == document["scale"]
    assert checkpoint_scale(path) == SCALE and checkpoint_scale(path.parent) == SCALE
    assert load_model(path).scale == SCALE
    # A checkpoint written before: no scale, loads as it did.
    old = setup["old"]
    assert "scale" not in yaml.safe_load(old.with_suffix(".yaml").read_text())
    assert checkpoint_scale(old) is None and load_model(old).scale is None


def test_eval_on_larger_images_uses_the_checkpoint_scale_and_says_so(setup, tmp_path):
    dataset, checkpoint = setup["dataset"], setup["new"]
    default = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "default")
    assert default.code == 0, default.stderr
    (notice,) = _notice(default.stderr)
    assert notice.startswith(f"{checkpoint}: images resized to 32x24")
    assert "images at 32x24" in default.stdout
    metrics = json.loads((tmp_path / "default" / "metrics.json").read_text())
    assert metrics["scale"] == [32, 24]
    # The same figures as asking for that scale (which says nothing more: the user chose it).
    explicit = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "explicit",
                       "--scale", "32x24")  # fmt: skip
    assert explicit.code == 0 and not _notice(explicit.stderr)
    assert json.loads((tmp_path / "explicit" / "metrics.json").read_text()) == metrics
    # --scale overrides; at the images' own size the figures differ.
    full = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "full", "--scale", "56x40")
    assert full.code == 0 and not _notice(full.stderr) and "images at 56x40" in full.stdout
    at_full = json.loads((tmp_path / "full" / "metrics.json").read_text())
    assert at_full["scale"] == [56, 40] and at_full["iou"] != metrics["iou"]


def test_an_old_checkpoint_runs_at_the_images_own_size_as_before(setup, tmp_path):
    dataset, checkpoint = setup["dataset"], setup["old"]
    result = run_cli("eval", checkpoint, dataset, "--out", tmp_path / "old")
    assert result.code == 0 and not _notice(result.stderr)
    assert "images at their own size" in result.stdout
    assert json.loads((tmp_path / "old" / "metrics.json").read_text())["scale"] is None
    predictions = run_cli("eval", "--predictions", tmp_path, dataset, "--out", tmp_path / "p")
    assert predictions.code == 2  # (no .npy here) the scale never enters --predictions
    assert "images at" not in predictions.stdout


def test_predict_uses_the_checkpoint_scale(setup, tmp_path):
    images, checkpoint = setup["dataset"] / "images", setup["new"]
    default = run_cli("predict", checkpoint, images, "--out", tmp_path / "default")
    assert default.code == 0, default.stderr
    assert len(_notice(default.stderr)) == 1 and "segmented at 32x24" in default.stdout
    explicit = run_cli("predict", checkpoint, images, "--out", tmp_path / "explicit",
                       "--scale", "32x24")  # fmt: skip
    full = run_cli("predict", checkpoint, images, "--out", tmp_path / "full", "--scale", "56x40")
    assert explicit.code == 0 and full.code == 0 and not _notice(full.stderr)
    names = sorted(p.name for p in (tmp_path / "default").glob("*.png"))
    assert names and all(
        np.array_equal(read_label(tmp_path / "default" / n), read_label(tmp_path / "explicit" / n))
        for n in names
    )
    assert read_label(tmp_path / "default" / names[0]).shape == (40, 56)  # at the image's size
    assert any(
        not np.array_equal(read_label(tmp_path / "default" / n), read_label(tmp_path / "full" / n))
        for n in names
    )


def test_map_and_select_use_the_checkpoint_scale(setup, tmp_path):
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    checkpoint = setup["new"]
    result = run_cli("map", log, "--out", tmp_path / "map", "--checkpoint", checkpoint)
    assert result.code == 0, result.stderr
    assert len(_notice(result.stderr)) == 1 and f"{checkpoint} at 32x24" in result.stdout
    assert yaml.safe_load((tmp_path / "map" / "map.yaml").read_text())["scale"] == [32, 24]
    result = run_cli("map", log, "--out", tmp_path / "map2", "--checkpoint", checkpoint,
                     "--scale", "40x30")  # fmt: skip
    assert result.code == 0 and not _notice(result.stderr)
    assert yaml.safe_load((tmp_path / "map2" / "map.yaml").read_text())["scale"] == [40, 30]
    result = run_cli("select", log, "--checkpoint", checkpoint, "--out", tmp_path / "sel",
                     "--budget", "1")  # fmt: skip
    assert result.code == 0, result.stderr
    assert len(_notice(result.stderr)) == 1 and "frames segmented at 32x24" in result.stdout
    assert yaml.safe_load((tmp_path / "sel" / "select.yaml").read_text())["scale"] == [32, 24]


def test_a_bad_recorded_scale_is_one_line(setup, tmp_path):
    from safetensors.torch import load_file, save_file

    document = yaml.safe_load(setup["new"].with_suffix(".yaml").read_text())
    document["scale"] = {"train": None, "validation": [0, 24]}
    bad = tmp_path / "bad.safetensors"
    save_file(load_file(setup["new"]), bad, metadata={"fewshot": json.dumps(document)})
    result = run_cli("eval", bad, setup["dataset"], "--out", tmp_path / "o")
    assert_one_line_error(result, "bad.safetensors", "scale.validation", "[0, 24]")


@pytest.mark.slow
def test_train_records_the_training_and_validation_scale(tmp_path):
    from tests.support.datasets import make_color_dataset

    data = make_color_dataset(tmp_path / "toy", n=4)
    result = run_cli("train", "tiny", "--data", data, "--out", tmp_path / "run", "--epochs", "1",
                     "--set", "workers=0", "--set", "validation.scale=[32, 24]")  # fmt: skip
    assert result.code == 0, result.stderr
    for name in ("best", "last"):
        recorded = checkpoint_scale(tmp_path / "run" / "checkpoints" / f"{name}.safetensors")
        assert recorded == CheckpointScale(train=(32, 32), validation=(32, 24))
