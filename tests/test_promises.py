"""The README's promises under real use (issue 18): an output never destroys or modifies an
input, a killed command leaves no debris and no processes, outputs are readable by the team.

Each promise of the README's "What is guaranteed" section names its test here.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from conftest import assert_one_line_error, run_cli, tree_digest
from test_evaluate_support import make_checkpoint, make_dataset

from fewshot_seg.atomic import refuse_output_inside_inputs
from fewshot_seg.data.toy import write_toy_yamaha
from fewshot_seg.errors import FewshotError
from fewshot_seg.mapping.testing import write_synthetic_log


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """One of each input kind: a dataset, a checkpoint, a folder of images, a log, a YCOR-like
    release and an experiment config with its data root."""
    root = tmp_path_factory.mktemp("inputs")
    dataset = make_dataset(root / "data" / "test", count=2, split="test")
    make_dataset(root / "data" / "train", count=4, split="train", seed=1)
    config = root / "grid.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "name": "grid",
                "train": "tiny",
                "set": ["epochs=1", "batch_size=2", "device=cpu"],
                "datasets": {"train": "train", "test": "test"},
                "settings": [
                    {"name": "few", "out_of_biome": [], "in_biome": "train", "shots": [2]}
                    | {"test": "test"}
                ],
                "seeds": [0],
            }
        )
    )
    return {
        "dataset": dataset,
        "data_root": root / "data",
        "images": dataset / "images",
        "checkpoint": make_checkpoint(root / "run" / "checkpoints" / "best.safetensors"),
        "log": write_synthetic_log(root / "log", scans=2),
        "release": write_toy_yamaha(root / "yamaha_v0", train=2, valid=1, size=(32, 24)),
        "config": config,
    }


def _commands(i: dict[str, Path], out: Path | str) -> dict[str, list]:
    """Each command aimed (``--overwrite`` where it has one) at ``out``."""
    return {
        "eval": ["eval", i["checkpoint"], i["dataset"], "--out", out, "--overwrite"],
        "eval-predictions": ["eval", "--predictions", i["images"], i["dataset"], "--out", out],
        "predict": ["predict", i["checkpoint"], i["images"], "--out", out, "--overwrite"],
        "sparsify": ["sparsify", i["dataset"], out, "--overwrite"],
        "remap": ["remap", "yamaha", i["release"], out, "--overwrite"],
        "map": ["map", i["log"], "--out", out, "--overwrite"],
        "select": [
            "select",
            i["log"],
            "--checkpoint",
            i["checkpoint"],
            "--out",
            out,
            "--budget",
            "1",
            "--overwrite",
        ],  # fmt: skip
        "experiment": ["experiment", i["config"], "--data-root", i["data_root"], "--out", out],
        "show": ["show", i["dataset"], "--out", out, "--overwrite"],
        "stats": ["stats", i["dataset"], "--out", out],
    }


#: (command, the input its output is aimed at, how: the input itself, a folder inside it, or
#: a folder holding it).
COLLISIONS = [
    ("eval", "dataset", "is"),
    ("eval", "dataset", "inside"),
    ("eval", "checkpoint", "contains"),
    ("eval-predictions", "images", "is"),
    ("predict", "images", "is"),
    ("predict", "checkpoint", "contains"),
    ("sparsify", "dataset", "is"),
    ("sparsify", "dataset", "contains"),
    ("remap", "release", "is"),
    ("remap", "release", "inside"),
    ("map", "log", "is"),
    ("map", "log", "inside"),
    ("select", "log", "is"),
    ("select", "checkpoint", "contains"),
    ("experiment", "data_root", "is"),
    ("experiment", "dataset", "inside"),
    ("show", "dataset", "is"),
    ("stats", "dataset", "inside"),
]


@pytest.mark.parametrize(("command", "target", "how"), COLLISIONS)
def test_an_output_aimed_at_an_input_is_refused_and_nothing_is_touched(
    inputs, command, target, how
):
    """Promise 1: `--overwrite` aimed at an input (the input, a folder inside it, a folder
    holding it) exits 2 naming the input, and every input is byte-for-byte unchanged."""
    path = inputs[target]
    out = {"is": path, "inside": path / "out.md", "contains": path.parent}[how]
    before = {name: tree_digest(p) if p.is_dir() else p.read_bytes() for name, p in inputs.items()}
    result = run_cli(*_commands(inputs, out)[command])
    assert_one_line_error(result, "the output", str(out))
    after = {name: tree_digest(p) if p.is_dir() else p.read_bytes() for name, p in inputs.items()}
    assert after == before


@pytest.mark.parametrize("command", ["eval", "sparsify", "map"])
def test_an_output_reaching_an_input_through_a_symlink_is_refused(inputs, tmp_path, command):
    """Promise 1 through a symlink: a link to the input (or to its parent) is the input."""
    target = {"eval": "dataset", "sparsify": "dataset", "map": "log"}[command]
    link = tmp_path / "link"
    link.symlink_to(inputs[target], target_is_directory=True)
    before = tree_digest(inputs[target])
    result = run_cli(*_commands(inputs, link)[command])
    assert_one_line_error(result, "the output is the input")
    assert tree_digest(inputs[target]) == before
    parent = tmp_path / "parent_link"
    parent.symlink_to(inputs[target].parent, target_is_directory=True)
    result = run_cli(*_commands(inputs, parent / inputs[target].name / "sub")[command])
    assert_one_line_error(result, "the output lies inside the input")


def test_refuse_output_inside_inputs_names_each_relation(tmp_path):
    data = tmp_path / "data"
    (data / "images").mkdir(parents=True)
    for out, what in [
        (data, "is"),
        (data / "images" / "x", "lies inside"),
        (tmp_path, "contains"),
        (data / ".." / "data", "is"),
    ]:
        with pytest.raises(FewshotError, match=f"the output {what} the input"):
            refuse_output_inside_inputs(out, [None, tmp_path / "elsewhere", data])
    # Siblings, and names that only share a prefix, are fine.
    refuse_output_inside_inputs(tmp_path / "data-eval", [data])
    refuse_output_inside_inputs(tmp_path / "eval", [data, None])
