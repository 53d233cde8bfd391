"""Training that never loses a run.

SIGKILL at named points of the run (a real kill of a process of its own,
:mod:`tests.support.fewshot_process`), pre-emption signals that
write a mid-epoch state and exit 128 + signal, and the run folder that is created whole, locked
while trained and never left half-made.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from conftest import REPO, assert_one_line_error, run_cli, tree_digest
from safetensors.torch import load_file

from fewshot_seg.formats.images import write_label, write_rgb
from fewshot_seg.formats.run_folder import RunFolder
from tests.support.datasets import make_color_dataset
from tests.support.fewshot_process import run_fewshot

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Dropout and drop-path on: a resumed run must restore the RNG streams they draw from.
# 12 training images at batch 8: two optimizer steps per epoch (8 + 4 images).
SETS = ["--set", "workers=0", "--set", "model.decoder_dropout=0.1"]
SETS += ["--set", "model.drop_path_rate=0.1"]
EPOCHS = 3
#: The epoch line rounds the loss to 4 decimals, metrics.csv to 6 digits: two roundings of one
#: value, which a near-tie (2.054849 -> "2.0548" and "2.05485" -> "2.0549") sets apart.
LOSS_ROUNDING = 5e-5 + 1e-5


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A dataset and the uninterrupted run every interrupted one must equal."""
    root = tmp_path_factory.mktemp("resume")
    data = make_color_dataset(root / "toy", n=16, splits=("train", "train", "train", "val"))
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = run_cli(*_args(data, root / "whole"))
    finally:
        torch.set_num_threads(before)
    assert result.code == 0, result.stderr
    return data, root / "whole"


def _args(data, out, *extra):
    return ["train", "tiny", "--data", data, "--out", out, "--epochs", str(EPOCHS), *SETS, *extra]


def _train_process(data, out, kill: str, *extra) -> subprocess.CompletedProcess:
    """``fewshot train`` in a process of its own that the test hook kills or signals at ``kill``."""
    env = dict(os.environ, OMP_NUM_THREADS="1", FEWSHOT_TEST_KILL=kill)
    return run_fewshot(_args(data, out, *extra), env=env, cwd=REPO, timeout=300)


def _metrics(run) -> pd.DataFrame:
    return pd.read_csv(run / "metrics.csv").drop(columns=["seconds"])


def _assert_same_run(run, whole) -> None:
    """One metrics row per epoch, equal to the uninterrupted run's; the same weights to the bit."""
    pd.testing.assert_frame_equal(_metrics(run), _metrics(whole))
    assert _metrics(run)["epoch"].tolist() == list(range(1, EPOCHS + 1))
    a = load_file(run / "checkpoints/last.safetensors")
    b = load_file(whole / "checkpoints/last.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kill", "rows_left", "has_state"),
    [
        ("created:1", 0, False),  # the folder exists, no epoch has ended
        ("metrics:1", 1, False),  # the first row is written, its state is not (the bug)
        ("step:3", 1, True),  # mid-epoch 2: back to the state of epoch 1
        ("checkpoint:2", 2, True),  # between last.safetensors and state.pt of epoch 2
        ("state:2", 2, True),  # right after a commit
    ],
)
def test_sigkill_anywhere_then_resume_is_bit_identical(tmp_path, reference, cli, kill, rows_left,
                                                       has_state):  # fmt: skip
    data, whole = reference
    run = tmp_path / "run"
    killed = _train_process(data, run, kill)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    rows = len(pd.read_csv(run / "metrics.csv")) if (run / "metrics.csv").exists() else 0
    assert rows == rows_left
    assert (run / "checkpoints/state.pt").is_file() == has_state
    # The requeued job repeats the very command line it was started with, plus --resume.
    resumed = cli(*_args(data, run, "--resume"))
    assert resumed.code == 0, resumed.stderr
    assert ("starting from the beginning" in resumed.stderr) == (not has_state)
    _assert_same_run(run, whole)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kill", "signum", "step_in_epoch"),
    [
        ("step:3:*:TERM", signal.SIGTERM, 1),  # mid-epoch 2: a mid-epoch state
        ("step:2:*:USR1", signal.SIGUSR1, 2),  # SLURM's warning at the last step of epoch 1
        ("metrics:2:*:INT", signal.SIGINT, 0),  # while epoch 2 is being saved
        ("step:3:*:HUP", signal.SIGHUP, 1),  # the SSH session dropped mid-epoch 2
    ],
)
def test_preemption_signal_saves_a_mid_epoch_state(tmp_path, reference, cli, kill, signum,
                                                   step_in_epoch):  # fmt: skip
    data, whole = reference
    run = tmp_path / "run"
    stopped = _train_process(data, run, kill)
    assert stopped.returncode == 128 + signum, stopped.stderr
    assert "state saved" in stopped.stderr and "Traceback" not in stopped.stderr
    state = torch.load(run / "checkpoints/state.pt", weights_only=True)
    assert state["step_in_epoch"] == step_in_epoch
    done = {"step:2:*:USR1": (0, 2), "metrics:2:*:INT": (2, 4)}.get(kill, (1, 3))
    assert (state["epoch"], state["iteration"]) == done
    assert state["sampler_position"] == (8 if step_in_epoch == 1 else 12 * (step_in_epoch > 0))
    resumed = cli(*_args(data, run, "--resume"))
    assert resumed.code == 0, resumed.stderr
    _assert_same_run(run, whole)


def test_epoch_lines_off_a_terminal(tmp_path, reference, cli):
    data, _ = reference
    started = time.perf_counter()
    result = cli(*_args(data, tmp_path / "run"))
    wall = time.perf_counter() - started
    assert result.code == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("epoch ")]
    assert len(lines) == EPOCHS
    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    for line, row in zip(lines, metrics.itertuples(), strict=True):
        prefix = f"epoch {row.epoch}/{EPOCHS}  loss "
        assert line.startswith(prefix)
        assert abs(float(line[len(prefix) :].split()[0]) - row.train_loss) <= LOSS_ROUNDING
        assert f"lr {row.lr:.2e}" in line and f"val mIoU {row.val_miou:.2f}" in line
        assert " img/s  ETA " in line
        # The ETA is the mean time of the epochs so far times those left: at least their own
        # measured seconds, at most the whole command's wall time, shared out (rounded to 1 s).
        hours, minutes, seconds = map(int, line.rsplit("ETA ", 1)[1].split(":"))
        eta, left = 3600 * hours + 60 * minutes + seconds, EPOCHS - row.epoch
        so_far = metrics["seconds"].iloc[: row.epoch].sum()
        assert so_far / row.epoch * left - 1 <= eta <= wall / row.epoch * left + 1, (line, wall)
    assert lines[-1].endswith("ETA 0:00:00")


# ----------------------------------------------------------------------------- run folder


def _with_bad_label(root):
    data = make_color_dataset(root, n=6)
    label = np.full((32, 32), 9, dtype=np.uint8)  # 9 is no class of offroad6
    write_label(root / "labels" / "s003.png", label)
    return data


def test_bad_data_leaves_no_run_folder(tmp_path, cli):
    bad = _with_bad_label(tmp_path / "bad")
    run = tmp_path / "runs" / "r"
    assert_one_line_error(cli("train", "tiny", "--data", bad, "--out", run), "s003.png", "9")
    assert not run.parent.exists() or not any(run.parent.iterdir())  # no temporary either
    sized = make_color_dataset(tmp_path / "sized", n=4)
    write_rgb(sized / "images" / "s001.png", np.zeros((20, 32, 3), dtype=np.uint8))
    assert_one_line_error(cli("train", "tiny", "--data", sized, "--out", run), "s001", "32x20")
    assert not run.exists()
    # The data fixed, the same command now simply runs: nothing blocks it.
    good = make_color_dataset(tmp_path / "good", n=4)
    assert cli("train", "tiny", "--data", good, "--out", run, "--epochs", "1").code == 0
    names = {p.name for p in run.iterdir()}
    assert {"checkpoints", "class_weights.json", "composition.csv", "config.yaml"} <= names
    assert {"metrics.csv", "train.lock"} <= names
    assert (run / "train.lock").read_text().startswith(f"pid {os.getpid()} on ")


def test_overwrite_replaces_a_run_but_not_one_being_trained(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    run = tmp_path / "run"
    base = ["train", "tiny", "--data", data, "--out", run, "--epochs", "1", *SETS]
    assert cli(*base).code == 0
    assert_one_line_error(cli(*base), "already exists", "--resume", "--overwrite")
    before = tree_digest(run)
    with RunFolder(run).locked():  # another trainer holds the run (a real flock)
        assert_one_line_error(cli(*base, "--overwrite"), "being trained by another process")
        assert_one_line_error(cli(*base, "--resume"), "being trained by another process")
    assert tree_digest(run) == before
    assert_one_line_error(cli(*base, "--overwrite", "--resume"), "--overwrite", "--resume")
    (run / "checkpoints" / "junk.txt").write_text("from the old run")
    assert cli(*base, "--overwrite", "--epochs", "2").code == 0
    assert not (run / "checkpoints" / "junk.txt").exists()
    assert pd.read_csv(run / "metrics.csv")["epoch"].tolist() == [1, 2]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_out_inside_an_input_is_refused(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    before = tree_digest(data)
    for out in (data, data / "runs" / "r", tmp_path):
        result = cli("train", "tiny", "--data", data, "--out", out, "--overwrite")
        assert_one_line_error(result, str(out), "input")
    os.symlink(data, tmp_path / "alias")
    assert_one_line_error(cli("train", "tiny", "--data", tmp_path / "alias", "--out", data / "x"),
                          "inside the input")  # fmt: skip
    assert tree_digest(data) == before


def test_resume_without_a_run_starts_it_or_says_nothing_to_resume(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    run = tmp_path / "run"
    assert_one_line_error(cli("train", "tiny", "--out", run, "--resume"), "nothing to resume")
    result = cli("train", "tiny", "--data", data, "--out", run, "--epochs", "1", *SETS, "--resume")
    assert result.code == 0, result.stderr
    assert "no run folder yet: starting from the beginning" in result.stderr


def test_a_tiny_scale_on_large_images_warns(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=3, size=32)
    for i in range(3):  # 256x128 images, labels to match
        write_rgb(data / "images" / f"s00{i}.png", np.zeros((128, 256, 3), dtype=np.uint8))
        write_label(data / "labels" / f"s00{i}.png", np.full((128, 256), i, dtype=np.uint8))
    result = cli("train", "tiny", "--data", data, "--out", tmp_path / "run", "--epochs", "1",
                 "--set", "workers=0")  # fmt: skip
    assert result.code == 0, result.stderr
    assert "warning: augment.scale [32, 32] shrinks the 256x128 training images 8x" in (
        result.stderr
    )
    assert "use the 'cpu' config, or --set augment.scale=[64, 32]" in result.stderr
    # Said once, when the run starts: its resumption cannot change it (issue 31 item 3).
    resumed = cli("train", "tiny", "--data", data, "--out", tmp_path / "run", "--epochs", "2",
                  "--set", "workers=0", "--resume")  # fmt: skip
    assert resumed.code == 0 and "warning" not in resumed.stderr, resumed.stderr
    quiet = cli("train", "tiny", "--data", data, "--out", tmp_path / "run2", "--epochs", "1",
                "--set", "workers=0", "--set", "augment.scale=[64, 32]")  # fmt: skip
    assert quiet.code == 0 and "warning" not in quiet.stderr


def test_cpu_config_is_sized_for_real_images(tmp_path):
    """`cpu` holds the ycor_cpu settings.

    It trains 1024x512 images without the warning that the tiny config's 32x32 scale gives
    them.
    """
    from fewshot_seg.train import load_train_config
    from fewshot_seg.train.start import check_scale as _check_scale
    from fewshot_seg.workflows.experiment import load_experiment

    cpu = load_train_config("cpu")
    assert cpu.augment.scale == (256, 128) and cpu.augment.crop == (128, 128)
    assert (cpu.batch_size, cpu.epochs, cpu.optimizer.lr) == (4, 200, 0.02)
    assert cpu.validation.scale == (256, 128) and cpu.model["encoder_kwargs"]["embed_dim"] == 64
    assert load_experiment("ycor_cpu", check_data=False).train == "cpu"
    image = tmp_path / "frame.png"
    write_rgb(image, np.zeros((512, 1024, 3), dtype=np.uint8))
    assert _check_scale(cpu, [image]) is None
    warning = _check_scale(load_train_config("tiny"), [image])
    assert warning is not None and "1024x512 training images 32x (to about 32x16)" in warning


def test_the_cpu_config_does_not_warn_to_use_the_cpu_config(tmp_path):
    """Issue 31 item 3: YCOR's 1024x544 images are shrunk 4.25x by `cpu`, as it means to.

    On main every start and resume of `fewshot train cpu` on YCOR warned "use the 'cpu'
    config". Full-size RELLIS-3D frames (1920x1200, 9x) still warn, with a scale to use.
    """
    from fewshot_seg.train import load_train_config
    from fewshot_seg.train.start import CPU_SCALE
    from fewshot_seg.train.start import check_scale as _check_scale

    cpu = load_train_config("cpu")
    assert cpu.augment.scale == CPU_SCALE
    ycor, rellis = tmp_path / "ycor.png", tmp_path / "rellis.png"
    write_rgb(ycor, np.zeros((544, 1024, 3), dtype=np.uint8))
    write_rgb(rellis, np.zeros((1200, 1920, 3), dtype=np.uint8))
    assert _check_scale(cpu, [ycor]) is None
    warning = _check_scale(cpu, [rellis])
    assert warning is not None and "1920x1200 training images 9x" in warning
    assert "'cpu' config" not in warning and "--set augment.scale=[480, 300]" in warning


def test_the_terminal_bar_shows_the_last_val_miou(tmp_path, reference, cli, monkeypatch):
    data, _ = reference
    monkeypatch.setenv("TTY_COMPATIBLE", "1")  # rich draws its bar as on a terminal
    monkeypatch.setenv("TTY_INTERACTIVE", "1")
    result = cli(*_args(data, tmp_path / "run"))
    assert result.code == 0, result.stderr
    last = pd.read_csv(tmp_path / "run" / "metrics.csv")["val_miou"].iloc[-1]
    assert f"val mIoU {last:.2f}" in result.stderr and "img/s" in result.stderr
    # Issue 31 item 6: each epoch's line stays above the bar (on main the bar overwrote them).
    for row in pd.read_csv(tmp_path / "run" / "metrics.csv").itertuples():
        printed = re.search(rf"epoch {row.epoch}/3  loss ([0-9.]+)  lr ", result.stderr)
        assert printed and abs(float(printed.group(1)) - row.train_loss) <= LOSS_ROUNDING


@pytest.mark.slow
def test_resume_refuses_a_changed_argument_and_records_a_new_epoch_count(tmp_path, cli):
    """Issue 31 item 5: on main `--shots 12` resumed a 10-shot run silently (exit 0).

    A resumed command that would train another run is refused, naming the argument and both
    values, and nothing is touched; `--epochs` is applied and recorded in `config.yaml`.
    """
    inside = make_color_dataset(tmp_path / "in", n=20, seed=2)
    other = make_color_dataset(tmp_path / "other", n=4)
    run = tmp_path / "run"
    base = ["train", "tiny", "--in-biome", inside, "--out", run, "--set", "workers=0"]
    started = cli(*base, "--shots", "10", "--epochs", "1")
    assert started.code == 0, started.stderr
    before = tree_digest(run)
    cases = [
        (["--shots", "12"], ["config.yaml", "--resume: --shots is 10 in this run, 12 in the"]),
        (["--shots", "10", "--data", other], ["--data is none in this run", str(other)]),
        (["--shots", "10", "--set", "optimizer.lr=0.5"], ["--set optimizer.lr is 0.05", "0.5"]),
        (["--shots", "10", "--set", "seed=3"], ["--set seed is 0 in this run, 3"]),
    ]
    for extra, fragments in cases:
        assert_one_line_error(cli(*base, *extra, "--epochs", "1", "--resume"), *fragments)
    other_config = cli("train", "cpu", "--out", run, "--resume")
    assert_one_line_error(other_config, "(of cpu) is", "in this run")
    assert tree_digest(run) == before  # refused before anything was written
    longer = cli(*base, "--shots", "10", "--epochs", "2", "--resume")
    assert longer.code == 0, longer.stderr
    assert "config.yaml: --resume: epochs 1 -> 2 (recorded here)" in longer.stderr
    assert yaml.safe_load((run / "config.yaml").read_text())["epochs"] == 2
    assert pd.read_csv(run / "metrics.csv")["epoch"].tolist() == [1, 2]
    # The requeued job's own command, or just CONFIG and --out: the run as recorded.
    for again in ([*base, "--shots", "10", "--epochs", "2"], ["train", "tiny", "--out", run]):
        result = cli(*again, "--resume")
        assert result.code == 0 and "--resume:" not in result.stderr, result.stderr
    assert yaml.safe_load((run / "config.yaml").read_text())["epochs"] == 2
