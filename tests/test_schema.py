"""Typed config schemas (fewshot_seg.core.schema).

Key-path errors, ``--set`` overrides, and overrides through the CLI into the run folder's
resolved ``config.yaml``.
"""

from __future__ import annotations

from typing import Annotated

import pydantic
import pytest
import yaml
from conftest import assert_one_line_error

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import (
    Float,
    Int,
    Name,
    Schema,
    apply_overrides,
    null_as,
    parse_override,
    validate,
)
from tests.support.datasets import make_color_dataset


class Inner(Schema):
    lr: Annotated[Float, pydantic.Field(gt=0)] = 0.1
    steps: Int = 3


class Item(Schema):
    name: str
    weight: Annotated[Float, pydantic.Field(ge=0)] = 1.0


class Outer(Schema):
    title: str
    inner: Inner = Inner()
    items: list[Item] = []


def _message(data, **kwargs) -> str:
    with pytest.raises(FewshotError) as error:
        validate(Outer, data, "some/file.yaml", **kwargs)
    assert error.value.path == "some/file.yaml"
    return error.value.message


def test_errors_name_the_key_path_and_the_file():
    assert _message({"title": "t", "inner": {"lr": -1}}).startswith("inner.lr: ")
    assert "(got -1)" in _message({"title": "t", "inner": {"lr": -1}})
    assert _message(
        {"title": "t", "items": [{"name": "a"}, {"name": "b", "weight": -2}]}
    ).startswith("items[1].weight: ")
    assert _message({"inner": {}}) == "title: required key is missing"
    assert _message({"title": "t", "items": [{}]}) == "items[0].name: required key is missing"
    # Every unknown key at once, nested ones with their path; the kind names the config.
    assert _message({"title": "t", "colour": 1, "inner": {"rate": 2}}) == (
        "unknown config keys: colour, inner.rate"
    )
    assert _message({"title": "t", "x": 1}, kind="experiment") == "unknown experiment keys: x"
    # A section given as a plain value; a prefix places a nested section in its file.
    assert _message({"title": "t", "inner": 3}) == "inner: expected a mapping (got 3)"
    assert _message({"title": "t", "inner": {"lr": 0}}, prefix="train").startswith(
        "train.inner.lr: "
    )
    # Further problems are counted, not lost.
    assert _message({"title": "t", "inner": {"lr": 0, "steps": "many"}}).endswith(
        "(and 1 more problems)"
    )
    with pytest.raises(FewshotError, match="config must be a mapping"):
        validate(Outer, [1, 2], "list.yaml")


def test_numbers_refuse_booleans_and_names_take_numbers():
    assert "not a boolean" in _message({"title": "t", "inner": {"steps": True}})
    assert "not a boolean" in _message({"title": "t", "inner": {"lr": True}})
    assert validate(Outer, {"title": 2024}, "f.yaml").title == "2024"  # name: 2024
    config = validate(Outer, {"title": "t", "inner": {"steps": 4}}, "f.yaml")
    with pytest.raises(pydantic.ValidationError):
        config.title = "changed"  # frozen


def test_override_parsing():
    assert parse_override("optimizer.lr=1e-4") == (["optimizer", "lr"], 1e-4)
    assert parse_override("augment.crop=null") == (["augment", "crop"], None)
    assert parse_override("model.pretrained=false") == (["model", "pretrained"], False)
    assert parse_override("augment.scale=[128, 96]") == (["augment", "scale"], [128, 96])
    assert parse_override("path=C:/data/x") == (["path"], "C:/data/x")  # not YAML: the text
    assert parse_override("name=") == (["name"], "")
    for bad in ("no_equals", "=3", "a..b=1", ".a=1"):
        with pytest.raises(FewshotError, match="expected KEY.PATH=VALUE") as error:
            parse_override(bad)
        assert error.value.path == "--set"


def test_overrides_apply_in_order_and_are_checked_like_the_file():
    data = {"title": "t", "inner": {"lr": 0.5}}
    changed = apply_overrides(data, ["inner.steps=7", "inner.lr=0.2", "inner.lr=0.3"])
    assert changed == {"title": "t", "inner": {"lr": 0.3, "steps": 7}}
    assert data == {"title": "t", "inner": {"lr": 0.5}}  # the input is not modified
    assert apply_overrides({"title": "t"}, ["inner.lr=2"]) == {"title": "t", "inner": {"lr": 2}}
    with pytest.raises(FewshotError, match="title is not a mapping"):
        apply_overrides(data, ["title.sub=1"])
    config = validate(Outer, data, "f.yaml", overrides=["inner.steps=9"])
    assert config.inner.steps == 9 and config.inner.lr == 0.5
    # An error at a key an override set names the override as well as the file.
    message = _message(data, overrides=["inner.lr=-3"])
    assert message.startswith("inner.lr: ") and message.endswith("(from --set inner.lr=-3)")
    message = _message(data, overrides=["inner.rate=1"])
    assert message == "unknown config keys: inner.rate (from --set inner.rate=1)"
    assert "--set" not in _message({"title": "t", "inner": {"lr": -1}}, overrides=["title=u"])


def test_train_config_overrides_and_nested_model_errors():
    from fewshot_seg.train import load_train_config

    config = load_train_config("tiny", ["optimizer.lr=0.02", "model.decoder_layers=1"])
    assert config.optimizer.lr == 0.02 and config.model["decoder_layers"] == 1
    assert config.segmenter_config(6).decoder_layers == 1
    # model=NAME swaps the section; model.KEY changes the one in use, in either order.
    swapped = load_train_config("paper", ["model.decoder_layers=1", "model=segmenter_tiny"])
    assert swapped.model["encoder_kwargs"]["embed_dim"] == 64
    assert swapped.model["decoder_layers"] == 1
    cases = {
        "model.nope=1": "unknown model keys: model.nope (from --set model.nope=1)",
        "model.image_size=[1, 2, 3]": "model.image_size: needs (height, width)",
        "optimizer.nope=1": "unknown config keys: optimizer.nope",
        "sampling.mode=often": "sampling.mode: ",
        "augment.scale=[1]": "augment.scale: expected two positive integers",
        "epochs=0": "epochs: ",
    }
    for override, fragment in cases.items():
        with pytest.raises(FewshotError) as error:
            load_train_config("tiny", [override])
        assert error.value.path.endswith("tiny.yaml")
        assert fragment in error.value.message and "--set" in error.value.message, override


def test_select_and_experiment_configs_take_overrides():
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.workflows.experiment import load_experiment

    select = load_select_config("default", ["weights.novelty=3", "windows.reverse_s=1"])
    assert select.weights["novelty"] == 3.0 and select.weights["reverse"] == 2.0
    assert select.windows.reverse_s == 1.0
    with pytest.raises(FewshotError, match=r"weights: unknown signals speed"):
        load_select_config("default", ["weights.speed=1"])
    experiment = load_experiment(
        "ycor_cpu", check_data=False, overrides=["seeds=[7]", "eval.threshold=0.4"]
    )
    assert experiment.seeds == [7] and experiment.eval["threshold"] == 0.4
    assert experiment.document["seeds"] == [7]  # written to the experiment folder as run
    with pytest.raises(FewshotError, match=r"eval.mode: .*\(from --set eval.mode=tiles\)"):
        load_experiment("ycor_cpu", check_data=False, overrides=["eval.mode=tiles"])


@pytest.mark.usefixtures("one_torch_thread")
def test_train_set_through_the_cli(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    run = tmp_path / "run"
    bad = cli("train", "tiny", "--data", data, "--out", run, "--set", "optimizer.nope=1")
    assert_one_line_error(bad, "tiny.yaml", "optimizer.nope", "--set")
    malformed = cli("train", "tiny", "--data", data, "--out", run, "--set", "epochs")
    assert_one_line_error(malformed, "--set", "KEY.PATH=VALUE")
    assert not run.exists()  # nothing half-written
    good = cli(
        "train", "tiny", "--data", data, "--out", run,
        "--set", "epochs=1", "--set", "workers=0", "--set", "optimizer.lr=0.02",
        "--set", "augment.crop=null",
    )  # fmt: skip
    assert good.code == 0, good.stderr
    resolved = yaml.safe_load((run / "config.yaml").read_text())
    assert resolved["optimizer"]["lr"] == 0.02 and resolved["augment"]["crop"] is None
    assert resolved["epochs"] == 1
    # The resolved file is itself a config that gives the same values (what --resume reads).
    from fewshot_seg.train import load_train_config

    again = load_train_config(run / "config.yaml")
    assert again.optimizer.lr == 0.02 and again.augment.crop is None
    assert again.to_dict() == resolved


def test_experiment_and_select_set_through_the_cli(tmp_path, cli):
    listed = cli("experiment", "ycor_cpu", "--dry-run", "--set", "seeds=[5]")
    assert listed.code == 0, listed.stderr
    assert listed.stdout.split() == ["ycor_n10_seed5", "ycor_n25_seed5", "ycor_n50_seed5"]
    bad = cli("experiment", "ycor_cpu", "--dry-run", "--set", "seeds=[-1]")
    assert_one_line_error(bad, "ycor_cpu.yaml", "seeds", "--set seeds=[-1]")
    selection = cli(
        "experiment", "select_vs_random", "--dry-run", "--set", "seeds=[4]",
        "--set", "ablation_budgets=[]",
    )  # fmt: skip
    assert selection.code == 0, selection.stderr
    assert "zero_shot_seed4" in selection.stdout.split() and "seed0" not in selection.stdout
    picked = cli(
        "select", tmp_path / "log", "--checkpoint", tmp_path / "none.safetensors",
        "--out", tmp_path / "picks", "--budget", "3", "--set", "weights.speed=1",
    )  # fmt: skip
    assert_one_line_error(picked, "default.yaml", "unknown signals speed", "--set")
    assert not (tmp_path / "picks").exists()


class Sections(Schema):
    names: list[Name] = []
    table: dict[str, Int] = {}
    _null_is_empty = null_as(list, "names")
    _null_is_no_table = null_as(dict, "table")


def test_null_sections_are_empty_and_names_are_not():
    assert validate(Sections, {"names": None, "table": None}, "s.yaml") == Sections()
    assert validate(Sections, {"names": ["a"]}, "s.yaml").names == ["a"]
    with pytest.raises(FewshotError, match=r"names\[0\]: String should have at least 1"):
        validate(Sections, {"names": [""]}, "s.yaml")
