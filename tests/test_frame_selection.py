"""The label-efficiency experiment at toy size.

`fewshot experiment` of a `kind: frame_selection` config: the world, the zero-shot model, the
strategies' picks (select's equal to `fewshot select`'s), the few-shot runs, the hazard maps,
the tables and the plot, a rerun that repeats nothing; the shipped config; bad configs.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.select.ranking import SIGNALS, load_select_config
from fewshot_seg.workflows.frame_selection_config import (
    load_selection_experiment,
    strategy_config,
)

TOY = {
    "name": "toy_selection",
    "kind": "frame_selection",
    "train": "demo_cpu",
    "set": ["device=cpu", "batch_size=4"],
    "world": {
        "out_of_biome": ["mojave"],
        "new_biome": "chaparral",
        "images": 10,
        "size": [48, 32],
        "drive": {"rate_hz": 1.0, "azimuth_steps": 64},
    },
    "zero_shot_epochs": 1,
    "finetune_epochs": 1,
    "strategies": ["select", "random"],
    "budgets": [3],
    "seeds": [0],
    "select": {"min_gap_s": 2.0},
    "threads": 1,
    # Runs and maps one at a time in this process: at this size starting worker processes
    # (each importing torch) is most of the work. The demo test and test_experiment.py run
    # the worker-process paths.
    "jobs": 1,
}


def _config(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "toy.yaml"
    path.write_text(yaml.safe_dump({**TOY, **changes}, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory) -> tuple[Path, Path, str]:
    root = tmp_path_factory.mktemp("selection")
    config = _config(root)
    out = root / "out"
    result = run_cli("experiment", config, "--out", out)
    assert result.code == 0, result.stderr
    return config, out, result.stdout


@pytest.mark.slow
def test_toy_experiment_runs_every_stage_and_reports(toy_run):
    config, out, stdout = toy_run
    results = pd.read_csv(out / "results.csv")
    assert list(zip(results["strategy"], results["budget"], results["seed"], strict=True)) == [
        ("zero-shot", 0, 0),
        ("select", 3, 0),
        ("random", 3, 0),
    ]
    assert results["miou"].between(0, 100).all()
    assert results["picked"].tolist() == [0, 3, 3]
    # Each run's map of the popup drive was scored (the share is a number in [0, 1]).
    assert results["hazard_obstacle_fraction"].between(0, 1).all()
    for run in results["run"]:
        assert (out / "maps" / Path(run).name / "range" / "voxels.parquet").is_file()
    summary = pd.read_csv(out / "summary.csv")
    assert summary["seeds"].tolist() == [1, 1, 1]
    report = (out / "report.md").read_text()
    assert stdout.startswith("# toy_selection") and "## select − random, paired by seed" in report
    assert (out / "miou_vs_budget.png").stat().st_size > 1000
    assert (out / "experiment.yaml").is_file() and (out / "seconds.json").is_file()
    # The held-out set is the other drive's every frame, dense.
    test = read_dataset(out / "world" / "test")
    survey = read_dataset(out / "world" / "survey_frames")
    assert len(test.samples("test")) == len(test) > 0
    assert test.info.extra["frames"]["log"].endswith("test_drive")
    assert survey.info.extra["frames"]["log"].endswith("survey")


@pytest.mark.slow
def test_select_strategy_picks_what_fewshot_select_picks(toy_run, tmp_path):
    _, out, _ = toy_run
    checkpoint = out / "zero_shot/runs/zero_shot_n0_seed0/checkpoints/best.safetensors"
    result = run_cli(
        "select", out / "world/logs/survey", "--checkpoint", checkpoint, "--out", tmp_path / "p",
        "--budget", "3", "--min-gap", "2", "--device", "cpu",
        "--against", out / "world/datasets/mojave/sparse6",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    # The CLI, hence the experiment, segments at the size the checkpoint was validated at:
    # twice the world's (the demo's --model-scale), not the frames' own.
    from fewshot_seg.model.io import checkpoint_scale

    validated = checkpoint_scale(checkpoint).validation
    assert validated is not None and validated[0] == 2 * checkpoint_scale(checkpoint).train[0]
    assert yaml.safe_load((tmp_path / "p" / "select.yaml").read_text())["scale"] == list(validated)
    expected = pd.read_csv(tmp_path / "p" / "selection.csv")["stamp_ns"].tolist()
    cell = out / "picks" / "seed0" / "select_b3"
    assert pd.read_csv(cell / "selection.csv")["stamp_ns"].tolist() == expected
    picked = read_dataset(cell / "dataset")
    assert [s.id for s in picked.samples()] == [f"front_{s}" for s in expected]
    # The select run trained on exactly those frames (80/20 of 3: 2 train + 1 val) ...
    run = out / "few_shot/seed0/runs/select_b3_n3_seed0"
    composition = pd.read_csv(run / "composition.csv", dtype=str)
    in_biome = composition[composition["image"].str.contains("select_b3/dataset")]
    assert len(in_biome) == 3 and set(in_biome["role"]) == {"train", "val"}
    # ... and the random run on 3 frames drawn from every frame of the same drive.
    run = out / "few_shot/seed0/runs/random_n3_seed0"
    composition = pd.read_csv(run / "composition.csv", dtype=str)
    drawn = composition[composition["image"].str.contains("survey_frames")]
    assert len(drawn) == 3


@pytest.mark.slow
def test_rerun_repeats_nothing(toy_run):
    config, out, _ = toy_run
    before = pd.read_csv(out / "results.csv")
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("best.safetensors")}
    assert stamps  # the checkpoints whose rewrite the rerun must not do
    result = run_cli("experiment", config, "--out", out)
    assert result.code == 0, result.stderr
    assert {p: p.stat().st_mtime_ns for p in out.rglob("best.safetensors")} == stamps
    assert pd.read_csv(out / "results.csv").equals(before)
    status = run_cli("experiment", "--status", out)
    assert status.code == 0 and status.stdout.count("done") == 3, status.stdout


def test_strategies_and_the_ablation(tmp_path):
    base = load_select_config("default")
    uncertainty = strategy_config("uncertainty", base)
    assert uncertainty.weights == {s: float(s == "uncertainty") for s in SIGNALS}
    assert uncertainty.diversity == 0.0
    # Ranked by that signal alone, whatever the default's batch rule.
    assert uncertainty.method == "score" and not uncertainty.event_picks
    ablated = strategy_config("select-no-novelty", base)
    assert ablated.weights == {**base.weights, "novelty": 0.0}
    assert ablated.model_copy(update={"weights": base.weights}) == base
    experiment = load_selection_experiment(_config(tmp_path, ablation_budgets=[3], seeds=[0, 1]))
    cells = experiment.cells()
    assert len(cells) == 2 * (2 + len(SIGNALS))
    assert {s for s, _, _ in cells} == {"select", "random", *(f"select-no-{s}" for s in SIGNALS)}
    result = run_cli("experiment", _config(tmp_path, ablation_budgets=[3]), "--dry-run")
    assert result.code == 0, result.stderr
    assert result.stdout.split()[:3] == ["zero_shot_seed0", "select_b3_seed0", "random_b3_seed0"]


def test_named_variants_are_select_configs_with_overrides(tmp_path):
    variants = [
        "random",
        {"name": "kcenter", "set": ["method=kcenter", "event_picks=false"]},
        {"name": "typiclust-events", "set": ["method=typiclust", "event_picks=true"]},
    ]
    experiment = load_selection_experiment(_config(tmp_path, strategies=variants))
    assert experiment.strategies == ("random", "kcenter", "typiclust-events")
    base = load_select_config("default")
    kcenter = strategy_config("kcenter", base, experiment.variants)
    assert kcenter.method == "kcenter" and not kcenter.event_picks
    assert kcenter.weights == base.weights  # the rest is the default's
    events = strategy_config("typiclust-events", base, experiment.variants)
    assert events.method == "typiclust" and events.event_picks
    result = run_cli("experiment", _config(tmp_path, strategies=variants), "--dry-run")
    assert result.code == 0, result.stderr
    assert "kcenter_b3_seed0" in result.stdout.split()


def test_shipped_config_follows_the_demo():
    from fewshot_seg.workflows.demo import NEW_BIOME, OUT_OF_BIOME, DemoOptions

    experiment = load_selection_experiment("select_vs_random")
    assert experiment.out_of_biome == OUT_OF_BIOME and experiment.new_biome == NEW_BIOME
    assert experiment.size == DemoOptions().size and experiment.train == "demo_cpu"
    assert experiment.zero_shot_epochs == DemoOptions().epochs
    assert experiment.budgets == (5, 10, 25) and experiment.seeds == (0, 1, 2, 3, 4)
    # random against the default, the class-balanced rule alone and after the events, and
    # the default on the layout embedding.
    assert experiment.strategies == (
        "random", "stratified", "balanced", "balanced-events", "stratified-layout")  # fmt: skip
    assert {c[0] for c in experiment.cells()} == set(experiment.strategies)
    base = load_select_config(experiment.select_config)
    chosen = {name: strategy_config(name, base, experiment.variants) for name in
              experiment.strategies[1:]}  # fmt: skip
    assert chosen["stratified"] == base  # the shipped default, as measured
    assert (chosen["balanced"].method, chosen["balanced"].event_picks) == ("balanced", False)
    assert (chosen["balanced-events"].method, chosen["balanced-events"].event_picks) == (
        "balanced", True)  # fmt: skip
    assert chosen["stratified-layout"] == base.model_copy(update={"embedding": "layout"})


def test_drive_keys_left_out_follow_the_demo(tmp_path):
    from fewshot_seg.workflows.demo import DemoOptions

    demo = DemoOptions().drive_options()
    world = {k: v for k, v in TOY["world"].items() if k != "drive"}
    experiment = load_selection_experiment(_config(tmp_path, world=world))
    assert experiment.drive == {
        "rate_hz": demo.rate_hz,
        "azimuth_steps": demo.azimuth_steps,
        "camera_pitch_deg": demo.camera_pitch_deg,
    }
    partial = {**world, "drive": {"camera_pitch_deg": 6.0}}
    assert load_selection_experiment(_config(tmp_path, world=partial)).drive == {
        "rate_hz": demo.rate_hz,
        "azimuth_steps": demo.azimuth_steps,
        "camera_pitch_deg": 6.0,
    }
    # The demo's drives and the shipped experiment's look through the forward camera.
    assert load_selection_experiment("select_vs_random").drive["camera_pitch_deg"] == 6.0


def test_bad_selection_configs_are_one_line_errors(tmp_path):
    out = tmp_path / "out"
    cases = [
        ({"colour": 1}, "unknown experiment keys: colour"),
        ({"strategies": ["select", "oracle"]}, "oracle"),
        ({"strategies": [{"name": "k", "set": ["method=nearest"]}]}, "strategy k"),
        ({"strategies": [{"name": "random"}]}, "taken by a built-in"),
        ({"strategies": ["random", {"name": "k"}, {"name": "k"}]}, "distinct"),
        ({"budgets": [0, 5]}, "budgets"),
        ({"world": {**TOY["world"], "new_biome": "mojave"}}, "also an out-of-biome"),
        ({"world": {**TOY["world"], "out_of_biome": ["moon"]}}, "moon"),
        ({"world": {**TOY["world"], "new_biome": "mine/canyon.yaml"}}, "a biome file"),
        ({"sparsify": {"max_labeled": 3}}, "sparsify"),
        ({"set": ["optimizer.nope=1"]}, "nope"),
        ({"set": ["seed=3"]}, "seeds"),
    ]
    for change, fragment in cases:
        result = run_cli("experiment", _config(tmp_path, **change), "--out", out)
        assert_one_line_error(result, fragment)
    assert_one_line_error(
        run_cli("experiment", _config(tmp_path), "--out", out, "--launcher", "submitit"),
        "--launcher",
    )
    assert not out.exists()
