"""`fewshot experiment`.

A tiny grid of train + eval runs, Table 1 with mean and spread over seeds, the mIoU plot,
continuing an interrupted grid (a run killed mid-training resumes, in this process and as
submitit jobs), --status, the shipped configs, bad configs.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from conftest import REPO, assert_one_line_error, run_cli, tree_digest

from fewshot_seg.workflows.experiment import load_experiment
from tests.support.evaluate import make_dataset
from tests.support.fewshot_process import run_fewshot


def write_config(path: Path, **changes) -> Path:
    document = {
        "name": "tiny_grid",
        "train": "tiny",
        "set": [
            "epochs=1",
            "batch_size=2",
            "device=cpu",
            "augment.scale=[32, 32]",
            "augment.crop=[24, 24]",
        ],
        "datasets": {"in": "in_biome", "out": "out_of_biome", "test": "test"},
        "settings": [
            {"name": "few", "out_of_biome": [], "in_biome": "in", "shots": [2, 4], "test": "test"},
            {
                "name": "mixed",
                "out_of_biome": ["out"],
                "in_biome": "in",
                "shots": [0, 2],
                "test": "test",
            },
        ],
        "seeds": [0, 1],
        "eval": {"threshold": 0.5, "samples": 1},
        "caption": "Tiny model from scratch.",
    }
    document.update(changes)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


@pytest.fixture
def grid(tmp_path):
    make_dataset(tmp_path / "data" / "in_biome", count=6, split="train", seed=1)
    make_dataset(tmp_path / "data" / "out_of_biome", count=3, split="train", seed=2)
    make_dataset(tmp_path / "data" / "test", count=2, split="test", seed=3)
    return write_config(tmp_path / "grid.yaml"), tmp_path / "data"


@pytest.mark.slow
def test_tiny_grid_writes_table1_plot_and_continues(tmp_path, grid):
    config, data = grid
    out = tmp_path / "exp"
    result = run_cli("experiment", config, "--data-root", data, "--out", out)
    assert result.code == 0, result.stderr
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 8  # 2 settings x 2 shots x 2 seeds
    assert set(results["seed"]) == {0, 1}
    for row in results.itertuples():
        run = out / "runs" / f"{row.setting}_n{row.in_biome}_seed{row.seed}"
        metrics = json.loads((run / "eval" / "metrics.json").read_text())
        assert metrics["miou"] == pytest.approx(row.miou, abs=1e-4)
        composition = pd.read_csv(run / "composition.csv")
        assert (composition["origin"] == "in_biome").sum() == row.in_biome
        assert row.out_of_biome == (3 if row.setting == "mixed" else 0)
    table = pd.read_csv(out / "table1.csv")
    assert len(table) == 4
    for row in table.itertuples():
        runs = results[(results["setting"] == row.setting) & (results["in_biome"] == row.in_biome)]
        assert row.miou_mean == pytest.approx(runs["miou"].mean(), abs=1e-3)
        assert row.miou_sd == pytest.approx(np.std(runs["miou"], ddof=1), abs=1e-3)
    markdown = (out / "table1.md").read_text()
    assert "| Out-of-biome samples | In-biome samples | ground |" in markdown
    # The N shots and what trained on them: the 80/20 split's train part.
    assert "| 3 (out) | 0 |" in markdown and "| 0 (none) | 4 (3 train + 1 val) |" in markdown
    assert (results["in_biome_trained"] == results["in_biome"].map({0: 0, 2: 1, 4: 3})).all()
    assert " ± " in markdown and "Tiny model from scratch." in markdown
    assert (out / "miou_vs_shots.png").stat().st_size > 0
    assert result.stdout.startswith("# tiny_grid: Table 1")

    # Rerunning continues: finished runs are neither retrained nor re-evaluated.
    stamp = (out / "runs" / "few_n2_seed0" / "checkpoints" / "last.safetensors").stat().st_mtime_ns
    again = run_cli("experiment", config, "--data-root", data, "--out", out)
    assert again.code == 0, again.stderr
    after = (out / "runs" / "few_n2_seed0" / "checkpoints" / "last.safetensors").stat()
    assert after.st_mtime_ns == stamp
    assert pd.read_csv(out / "results.csv").equals(results)


def test_dry_run_lists_the_grid(tmp_path, grid):
    config, data = grid
    result = run_cli(
        "experiment", config, "--data-root", data, "--out", tmp_path / "x", "--dry-run"
    )
    assert result.code == 0, result.stderr
    assert result.stdout.split() == [
        f"{s}_n{n}_seed{seed}"
        for s, shots in (("few", (2, 4)), ("mixed", (0, 2)))
        for n in shots
        for seed in (0, 1)
    ]
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("name", ["ycor_cpu", "ycor_sim_cpu", "table1_yamaha", "table1_rellis"])
def test_shipped_experiment_configs_resolve(name):
    experiment = load_experiment(name, check_data=False)
    runs = list(experiment.runs())
    assert runs and len({r.name for r in runs}) == len(runs)
    if name == "ycor_cpu":
        assert sorted({r.shots for r in runs}) == [10, 25, 50]
        assert sorted({r.seed for r in runs}) == [0, 1]
    elif name == "ycor_sim_cpu":  # the four synthetic biomes are the out-of-biome set
        assert sorted({r.shots for r in runs}) == [0, 10, 25, 50]
        assert all(len(r.setting.out_of_biome) == 4 for r in runs)
    else:
        assert sorted({r.shots for r in runs}) == [0, 10, 25, 50]


def test_bad_experiment_configs_are_one_line_errors(tmp_path, grid):
    config, data = grid
    out = tmp_path / "exp"
    cases = [
        (
            {"settings": [{"name": "a", "in_biome": "nope", "shots": [2], "test": "test"}]},
            ["'nope' is not in datasets"],
        ),
        ({"seeds": []}, ["seeds must be a non-empty list"]),
        ({"surprise": 1}, ["unknown experiment keys: surprise"]),
        ({"set": ["epochs=1", "seed=3"]}, ["seed is given per run"]),
        ({"set": ["no_such_key=1"]}, ["no_such_key"]),
        ({"eval": {"mode": "tiles"}}, ["eval", "mode"]),
        (
            {"settings": [{"name": "a", "in_biome": "in", "shots": [0], "test": "test"}]},
            ["shots 0 needs out_of_biome"],
        ),
    ]
    for changes, fragments in cases:
        path = write_config(tmp_path / "bad.yaml", **changes)
        assert_one_line_error(
            run_cli("experiment", path, "--data-root", data, "--out", out), *fragments
        )
    result = run_cli("experiment", config, "--data-root", tmp_path / "elsewhere", "--out", out)
    assert_one_line_error(result, "elsewhere", "is not a dataset folder")
    assert not out.exists()


@pytest.mark.slow
def test_ycor_cpu_config_smoke(tmp_path, ycor_root):
    """The shipped ycor_cpu experiment.

    Shrunk to one seed, 2 shots and 1 epoch, on a few real YCOR images prepared as its header
    says (remap, sparsify, paper-test remap).
    """
    import dataclasses

    from fewshot_seg.labels.remap import RemapOptions, remap_dataset
    from fewshot_seg.labels.sparsify import SparsifyOptions, sparsify_dataset
    from fewshot_seg.workflows.experiment import run_experiment

    data = tmp_path / "data"
    remap_dataset(
        "yamaha",
        ycor_root,
        data / "ycor_train",
        options=RemapOptions(sample=3, keep_splits=("train",), crop_bottom=32, workers=1),
    )
    sparsify_dataset(data / "ycor_train", data / "ycor_train_sparse", SparsifyOptions(workers=1))
    remap_dataset(
        "yamaha",
        ycor_root,
        data / "ycor_test",
        options=RemapOptions(sample=2, keep_splits=("test",), crop_bottom=32, workers=1),
    )

    experiment = load_experiment("ycor_cpu", data_root=tmp_path)
    setting = dataclasses.replace(experiment.settings[0], shots=(2,))
    experiment = dataclasses.replace(
        experiment, settings=[setting], seeds=[0], overrides=[*experiment.overrides, "epochs=1"]
    )
    result = run_experiment(experiment, tmp_path / "exp")
    assert len(result.results) == 1
    metrics = json.loads(
        (tmp_path / "exp" / "runs" / "ycor_n2_seed0" / "eval" / "metrics.json").read_text()
    )
    assert metrics["pixels"] > 0.5 * 2 * 1024 * 512  # the dense test labels, not the sparse
    assert "| 0 (none) | 2 (1 train + 1 val) |" in result.table_markdown
    assert "trained from scratch" in result.table_markdown


# ----------------------------------------------------------------------------- surviving grids


def _small_grid(tmp_path, grid):
    """One setting, 2 shots, seeds 0 and 1, 3 epochs of 1 step: two runs."""
    _, data = grid
    config = write_config(
        tmp_path / "small.yaml",
        settings=[{"name": "few", "in_biome": "in", "shots": [2], "test": "test"}],
        set=["epochs=3", "batch_size=2", "device=cpu", "workers=0", "augment.scale=[32, 32]",
             "augment.crop=[24, 24]"],
    )  # fmt: skip
    return config, data


def _status(out) -> dict[str, str]:
    result = run_cli("experiment", "--status", out)
    assert result.code == 0, result.stderr
    return {line.split()[0]: line for line in result.stdout.splitlines()}


@pytest.mark.slow
@pytest.mark.parametrize(("kill", "code", "state"), [("step:2", -signal.SIGKILL, "failed"),
                                                  ("step:2:*:TERM", 143, "stopped")])  # fmt: skip
def test_local_grid_resumes_a_run_stopped_mid_training(tmp_path, grid, kill, code, state):
    config, data = _small_grid(tmp_path, grid)
    out = tmp_path / "exp"
    command = ["experiment", config, "--data-root", data, "--out", out]
    env = dict(os.environ, OMP_NUM_THREADS="1", FEWSHOT_TEST_KILL=kill,
               FEWSHOT_TEST_KILL_RUN="few_n2_seed0")  # fmt: skip
    killed = run_fewshot(command, env=env, cwd=REPO, timeout=300)
    assert killed.returncode == code, killed.stderr
    run = out / "runs" / "few_n2_seed0"
    saved = torch.load(run / "checkpoints/state.pt", weights_only=True)
    # SIGKILL: back to the state of epoch 1; SIGTERM: a state after step 2 (the 2nd epoch's).
    assert (saved["epoch"], saved["iteration"]) == ((1, 1) if code < 0 else (1, 2))
    status = _status(out)
    assert status["few_n2_seed0"].split()[1] == state
    assert ("killed" if code < 0 else "SIGTERM") in status["few_n2_seed0"]
    assert status["few_n2_seed1"].split()[1] == "pending"
    again = run_cli("experiment", config, "--data-root", data, "--out", out)
    assert again.code == 0, again.stderr
    assert "few_n2_seed0: resuming training" in again.stderr
    assert pd.read_csv(run / "metrics.csv")["epoch"].tolist() == [1, 2, 3]
    assert all(line.split()[1] == "done" for line in _status(out).values())


@pytest.mark.slow
def test_submitit_local_cluster_grid_with_a_killed_run(tmp_path, grid, monkeypatch):
    """Each run is a submitit job (real subprocesses of submitit's local cluster).

    One is SIGKILLed in its second epoch: the grid reports it, --status names it, and the same
    command continues it from its state while the finished run is kept.
    """
    submitit = pytest.importorskip("submitit")
    # submitit waits up to 15 s for a finished job's result file to appear, an allowance for a
    # cluster's network file system; the killed job never writes one, and here the files are
    # on the local disk, so the wait is idle time only.
    monkeypatch.setattr(submitit.local.local.LocalJob, "_results_timeout_s", 2)
    config, data = _small_grid(tmp_path, grid)
    out = tmp_path / "exp"
    args = ["experiment", config, "--data-root", data, "--out", out, "--launcher", "submitit",
            "--submitit-cluster", "local", "--gpus-per-run", "0", "--time-min", "10"]  # fmt: skip
    monkeypatch.setenv("PYTHONPATH", str(REPO))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("FEWSHOT_TEST_KILL", "step:2")
    monkeypatch.setenv("FEWSHOT_TEST_KILL_RUN", "few_n2_seed1")
    first = run_cli(*args)
    assert first.code == 2, first.stderr
    last = first.stderr.splitlines()[-1]  # after the progress lines, one error line
    assert last.startswith("error: ") and "1 of 2 runs did not finish" in last
    assert "few_n2_seed1" in last and "--status" in last and "Traceback" not in first.stderr
    status = _status(out)
    assert status["few_n2_seed0"].split()[1] == "done"
    assert status["few_n2_seed1"].split()[1] == "failed" and "job" in status["few_n2_seed1"]
    assert not (out / "table1.md").exists()  # the tables wait for every run
    kept = (out / "runs/few_n2_seed0/checkpoints/last.safetensors").stat().st_mtime_ns
    monkeypatch.delenv("FEWSHOT_TEST_KILL")
    second = run_cli(*args)
    assert second.code == 0, second.stderr
    assert (out / "runs/few_n2_seed0/checkpoints/last.safetensors").stat().st_mtime_ns == kept
    logs = "".join(p.read_text() for p in (out / "submitit").rglob("*_log.out"))
    assert "few_n2_seed1: resuming training" in logs
    metrics = pd.read_csv(out / "runs/few_n2_seed1/metrics.csv")
    assert metrics["epoch"].tolist() == [1, 2, 3]
    assert len(pd.read_csv(out / "results.csv")) == 2
    assert all(line.split()[1] == "done" for line in _status(out).values())


def test_out_inside_an_input_is_refused(tmp_path, grid):
    config, data = grid
    before = tree_digest(data)
    for out in (data / "in_biome", data / "test" / "exp", data):
        result = run_cli("experiment", config, "--data-root", data, "--out", out)
        assert_one_line_error(result, str(out), "input")
    assert tree_digest(data) == before
    assert_one_line_error(run_cli("experiment", "--status", tmp_path), "not an experiment")


def _table_counts(report) -> list[str]:
    """The (out-of-biome, in-biome) cells of a report's table.md row."""
    rows = [line for line in (report / "table.md").read_text().splitlines() if line[:1] == "|"]
    return [cell.strip() for cell in rows[2].split("|")[1:3]]  # after header and rule


@pytest.mark.slow
def test_eval_table_counts_the_in_biome_images_trained_on(tmp_path):
    """table.md's In-biome samples.

    The 80 % of the N shots that were trained on, and 0 on a test set of another biome.
    """
    from fewshot_seg.evaluate.evaluate import EvalOptions, evaluate_dataset
    from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter, read_dataset
    from fewshot_seg.train import compose, load_train_config, train_run
    from tests.support.datasets import make_color_dataset

    inside = make_color_dataset(tmp_path / "in", n=12, splits=("train", "train", "test"))
    outside = make_color_dataset(tmp_path / "out", n=6)
    composition = compose([outside], in_biome=inside, shots=5, seed=0)  # 4 train + 1 val
    run = tmp_path / "run"
    train_run(run, load_train_config("tiny", ["epochs=1", "workers=0"]), composition)
    checkpoint = run / "checkpoints" / "last.safetensors"
    evaluate_dataset(inside, tmp_path / "same", checkpoint, options=EvalOptions(samples=0))
    assert _table_counts(tmp_path / "same") == ["6", "4"]
    # The same images as a dataset of another biome: the model saw none of that biome.
    dataset = read_dataset(inside)
    with DatasetWriter(tmp_path / "desert", DatasetInfo("desert", "offroad6", biome="desert")) as w:
        for sample in dataset.samples("test"):
            rel = w.image_relpath(sample.id, ".png")
            (w.root / rel).parent.mkdir(parents=True, exist_ok=True)
            (w.root / rel).write_bytes(sample.image.read_bytes())
            label = w.write_label(sample.id, dataset.read_label(sample))
            w.add(id=sample.id, image=rel, label=label, split="test")
    evaluate_dataset(
        tmp_path / "desert", tmp_path / "other", checkpoint, options=EvalOptions(samples=0)
    )
    assert _table_counts(tmp_path / "other") == ["6", "0"]


@pytest.mark.slow
def test_a_run_being_run_elsewhere_is_left_to_it(tmp_path, grid):
    """Rerunning the command while an earlier job still runs a cell.

    That cell is not run a second time, the others are, and the tables wait for it.
    """
    from fewshot_seg.workflows.launch import CellStatus

    config, data = _small_grid(tmp_path, grid)
    out = tmp_path / "exp"
    args = ["experiment", config, "--data-root", data, "--out", out]
    with CellStatus(out, "few_n2_seed1").running():  # a live process holds the cell
        busy = run_cli(*args)
        assert busy.code == 2 and "1 runs are being run by another process" in busy.stderr
        assert "few_n2_seed1" in busy.stderr.splitlines()[-1]
        assert "running" in _status(out)["few_n2_seed1"]
        assert not (out / "runs" / "few_n2_seed1").exists()
        assert (out / "runs" / "few_n2_seed0" / "eval" / "metrics.json").is_file()
    done = run_cli(*args)
    assert done.code == 0, done.stderr
    assert len(pd.read_csv(out / "results.csv")) == 2


@pytest.mark.slow
def test_local_jobs_run_the_cells_in_worker_processes(tmp_path, grid):
    """--jobs 2: every cell trained and scored by a worker (one torch thread each).

    As one after another would: the same compositions, a status of done per cell.
    """
    config, data = grid
    config = write_config(config, seeds=[0])
    out = tmp_path / "exp"
    result = run_cli("experiment", config, "--data-root", data, "--out", out, "--jobs", "2")
    assert result.code == 0, result.stderr
    assert "2 at a time (1 torch thread(s) each)" in result.stderr
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 4
    for row in results.itertuples():
        name = f"{row.setting}_n{row.in_biome}_seed{row.seed}"
        status = json.loads((out / "status" / f"{name}.json").read_text())
        assert status["state"] == "done"
    serial = tmp_path / "serial"
    result = run_cli("experiment", config, "--data-root", data, "--out", serial)
    assert result.code == 0, result.stderr
    for name in ("few_n2_seed0", "mixed_n2_seed0"):
        compositions = [pd.read_csv(o / "runs" / name / "composition.csv") for o in (out, serial)]
        assert compositions[0].equals(compositions[1])


def test_eval_without_a_scale_runs_at_the_size_the_checkpoint_was_validated_at(tmp_path, grid):
    """As `fewshot eval CHECKPOINT`: `eval.scale` when given, else the checkpoint's."""
    from fewshot_seg import model as model_mod
    from fewshot_seg.model.io import CheckpointScale
    from fewshot_seg.workflows.experiment_config import eval_options

    config, data = grid
    tiny = model_mod.SegmenterConfig(
        encoder="vit_tiny_patch16_224", n_cls=6, image_size=(32, 32),
        encoder_kwargs={"embed_dim": 32, "depth": 1, "num_heads": 1, "patch_size": 16},
        decoder_layers=1, decoder_heads=1,
    )  # fmt: skip
    recorded = model_mod.save_checkpoint(
        model_mod.build_model(tiny), tmp_path / "recorded.safetensors",
        scale=CheckpointScale(train=(32, 32), validation=(64, 48)),
    )  # fmt: skip
    bare = model_mod.save_checkpoint(
        model_mod.build_model(tiny), tmp_path / "bare.safetensors", scale=CheckpointScale()
    )
    experiment = load_experiment(config, data)
    assert eval_options(experiment, recorded).inference.scale == (64, 48)
    assert eval_options(experiment, bare).inference.scale is None  # the images as stored
    assert eval_options(experiment).inference.scale is None
    given = load_experiment(
        write_config(tmp_path / "given.yaml", eval={"threshold": 0.5, "scale": [40, 24]}), data
    )
    assert tuple(eval_options(given, recorded).inference.scale) == (40, 24)
