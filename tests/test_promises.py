"""The README's promises under real use (issue 18).

An output never destroys or modifies an input, a killed command leaves no debris and no
processes, outputs are readable by the team.

Each promise of the README's "What is guaranteed" section names its test here.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, assert_one_line_error, run_cli, tree_digest

from fewshot_seg.core import atomic
from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.images import write_label
from tests.support.evaluate import make_checkpoint, make_dataset
from tests.support.terminal import sighup_as_from_a_terminal
from tests.support.toy import write_toy_yamaha
from tests.support.world import write_synthetic_log


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """One of each input kind.

    A dataset, a checkpoint, a folder of images, a log, a YCOR-like release and an experiment
    config with its data root.
    """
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
    masks = root / "exports" / "masks"  # a `masks` export of the dataset's first image
    masks.mkdir(parents=True)
    write_label(masks / "img00.png", np.zeros((40, 56), np.uint8))
    log = write_synthetic_log(root / "log", scans=2)
    map_dir = root / "map"
    assert run_cli("map", log, "--out", map_dir).code == 0
    return {
        "map": map_dir,
        "masks": masks,
        "dataset": dataset,
        "data_root": root / "data",
        "images": dataset / "images",
        "checkpoint": make_checkpoint(root / "run" / "checkpoints" / "best.safetensors"),
        "log": log,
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
        "map-eval": ["map-eval", i["map"], i["log"], "--out", out, "--overwrite"],
        "convert-log": ["convert-log", "bag", i["log"], out, "--topics", i["config"]],
        "show": ["show", i["dataset"], "--out", out, "--overwrite"],
        "stats": ["stats", i["dataset"], "--out", out],
        "ingest": [
            "ingest",
            "masks",
            i["masks"],
            out,
            "--images",
            i["images"],
            "--ontology",
            "offroad6",
            "--overwrite",
        ],  # fmt: skip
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
    ("map-eval", "log", "inside"),
    ("map-eval", "map", "is"),
    ("map-eval", "map", "contains"),
    ("convert-log", "log", "inside"),
    ("show", "dataset", "is"),
    ("stats", "dataset", "inside"),
    ("ingest", "images", "is"),
    ("ingest", "masks", "contains"),
]


@pytest.mark.parametrize(("command", "target", "how"), COLLISIONS)
def test_an_output_aimed_at_an_input_is_refused_and_nothing_is_touched(
    inputs, command, target, how
):
    """Promise 1.

    `--overwrite` aimed at an input (the input, a folder inside it, a folder holding it) exits 2
    naming the input, and every input is byte-for-byte unchanged.
    """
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


@pytest.mark.slow
def test_map_eval_writes_inside_its_map_only_a_new_or_earlier_evaluation(popup_log, tmp_path):
    """``--out MAP/eval`` is the documented place for a map's scores.

    Any other existing folder inside the map is refused, so ``--overwrite`` cannot delete a part
    of the map.
    """
    map_dir = tmp_path / "map"
    assert run_cli("map", popup_log, "--out", map_dir).code == 0
    (map_dir / "keep").mkdir()
    (map_dir / "keep" / "notes.txt").write_text("mine")
    before = tree_digest(map_dir)
    result = run_cli("map-eval", map_dir, popup_log, "--out", map_dir / "keep", "--overwrite")
    assert_one_line_error(result, "is not an earlier evaluation")
    assert tree_digest(map_dir) == before
    for _ in range(2):  # a new evaluation, then its replacement
        result = run_cli(
            "map-eval", map_dir, popup_log, "--out", map_dir / "eval", "--overwrite",
            "--no-compare",
        )  # fmt: skip
        assert result.code == 0, result.stderr
    assert (map_dir / "eval" / "map_metrics.json").is_file()
    assert (map_dir / "keep" / "notes.txt").read_text() == "mine"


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


# --- Promise 2: a stopped command leaves no temporaries and no processes ----------------------


def _children(pid: int) -> set[int]:
    """Pids of the live processes whose parent is ``pid`` (from /proc, Linux)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                found.add(int(stat.parent.name))
    return found


def _running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (already dead, waiting to be reaped)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _temporaries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if ".tmp-" in p.name)


def _stop_mid_run(args: list, out: Path, signum: int, group: bool, started) -> tuple[int, str]:
    """Run ``fewshot ARGS`` in a subprocess.

    Send ``signum`` once ``started(temporary)`` says it is mid-run (to its whole process group
    when ``group``, as a dropped SSH session does; else to it alone, as ``docker stop`` does);
    check that no temporary and no process of it is left; return its exit code and stderr.
    """
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    command = [sys.executable, "-m", "fewshot_seg", *map(str, args)]
    proc = subprocess.Popen(  # cwd: `python -m` puts it on sys.path before PYTHONPATH
        command,
        env=env,
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=sighup_as_from_a_terminal,  # also under `nohup make test`
    )
    workers: set[int] = set()
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            temps = _temporaries(out.parent)
            if temps and started(temps[0]):
                workers = _children(proc.pid)
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the command ended before it could be stopped"
        if group:
            os.killpg(proc.pid, signum)
        else:
            os.kill(proc.pid, signum)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert _temporaries(out.parent) == []
    assert not out.exists()
    deadline = time.monotonic() + 10
    while any(map(_running, workers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in workers if _running(pid)], "worker processes left running"
    return proc.returncode, stderr


@pytest.fixture(scope="module")
def big_release(tmp_path_factory) -> Path:
    """A YCOR-like release large enough that remap runs for a second or more."""
    root = tmp_path_factory.mktemp("big")
    return write_toy_yamaha(root / "yamaha_v0", train=120, valid=0, size=(320, 240), seed=0)


@pytest.fixture(scope="module")
def long_log(tmp_path_factory) -> Path:
    """A log long enough that `fewshot map` runs for a second or more."""
    root = tmp_path_factory.mktemp("long")
    return write_synthetic_log(root / "log", scans=150, lidar_shape=(720, 32))


def _labels_written(temporary: Path) -> bool:
    return any((temporary / "labels").glob("*.png"))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("signum", "group"), [(signal.SIGTERM, False), (signal.SIGHUP, True), (signal.SIGINT, True)]
)
def test_remap_stopped_by_a_signal_leaves_no_temporary_and_no_worker(
    big_release, tmp_path, signum, group
):
    """Promise 2 for remap and its process pool (2 workers)."""
    out = tmp_path / "out" / "ycor"
    out.parent.mkdir()
    args = ["remap", "yamaha", big_release, out, "--workers", "2"]
    code, stderr = _stop_mid_run(args, out, signum, group, _labels_written)
    assert code == 128 + signum, stderr
    assert stderr.strip().splitlines() == [f"error: stopped by {signal.Signals(signum).name}"]


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_map_stopped_by_a_signal_leaves_no_temporary(long_log, tmp_path, signum):
    """Promise 2 for map.

    Stopped once it has flushed its first tile (a 2 m window makes it flush as the vehicle
    moves), with most of the log still to fuse.
    """
    out = tmp_path / "out" / "map"
    out.parent.mkdir()

    def started(temporary: Path) -> bool:
        return any((temporary / ".tiles").glob("tile_*.parquet"))

    args = ["map", long_log, "--out", out, "--window", "2"]
    code, stderr = _stop_mid_run(args, out, signum, False, started)
    assert code == 128 + signum, stderr
    assert stderr.strip().splitlines() == [f"error: stopped by {signal.Signals(signum).name}"]


def _python(script: str) -> subprocess.CompletedProcess:
    """Run ``script`` in a fresh interpreter (no torch: its pools fork, as the CLI's do)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(  # cwd: `python -c` puts it on sys.path before PYTHONPATH
        [sys.executable, "-c", script],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_a_stop_signal_while_the_pool_starts_stops_the_command_at_once():
    """Promise 4 when the signal comes as work is submitted.

    Submitting holds the pool's lock and forks its workers: the stop waits until the work is
    submitted, then kills the workers and raises (it once shut the pool down from inside the
    handler, waiting forever for that lock; a signal inside fork's hooks was also lost).
    """
    script = """if True:
        import os, signal
        from concurrent.futures import process
        from fewshot_seg.core.errors import Terminated
        from fewshot_seg.core.parallel import parallel_map, stop_on_signals

        start = process.ProcessPoolExecutor._start_executor_manager_thread

        def signalled(pool):  # called by submit, under the pool's lock, before it forks
            os.kill(os.getpid(), signal.SIGTERM)
            start(pool)

        process.ProcessPoolExecutor._start_executor_manager_thread = signalled
        try:
            with stop_on_signals():
                list(parallel_map(abs, range(100), workers=2))
        except Terminated as stop:
            print("stopped by", stop)
        print("workers left:", len(__import__("multiprocessing").active_children()))
    """
    result = _python(script)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert result.stdout.splitlines() == ["stopped by SIGTERM", "workers left: 0"]


def test_under_nohup_pool_workers_keep_ignoring_sighup():
    """Under nohup the command ignores SIGHUP, and so do its workers.

    A dropped session sends it to the whole process group: workers dying of it would fail the
    command that goes on (BrokenProcessPool). Without nohup they die of it as before.
    """
    script = """if True:
        import signal
        from fewshot_seg.core.parallel import parallel_map, stop_on_signals

        for disposition in (signal.SIG_DFL, signal.SIG_IGN):  # as started, then under nohup
            signal.signal(signal.SIGHUP, disposition)
            with stop_on_signals():
                found = parallel_map(signal.getsignal, [signal.SIGHUP] * 2, workers=2)
                print(*(handler.name for handler in found))
    """
    result = _python(script)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert result.stdout.splitlines() == ["SIG_DFL SIG_DFL", "SIG_IGN SIG_IGN"]


def test_a_stop_signal_during_compiled_code_comes_after_it():
    """Promise 4 for numba's compiled functions (`fewshot map`).

    Their wrapper calls back into Python (to box the arrays they return): a stop raised there
    came out as ``SystemError: CPUDispatcher(...) returned a result with an exception set``, or
    as SIGSEGV. The signal here arrives at that moment, sent from inside the callback.
    """
    script = """if True:
        import os, signal
        import numpy as np
        from numba.core import serialize

        unpickle, armed = serialize._numba_unpickle, []

        def signalled(*args):  # numba's helper calls it from compiled code's wrapper
            if armed:
                armed.clear()
                os.kill(os.getpid(), signal.SIGTERM)
            return unpickle(*args)

        serialize._numba_unpickle = signalled  # before numba looks it up
        from fewshot_seg.core.errors import Terminated
        from fewshot_seg.core.geometry import CameraModel, project_to_pixels
        from fewshot_seg.core.parallel import stop_on_signals

        K = np.array([[50.0, 0, 32], [0, 50, 20], [0, 0, 1]])
        camera = CameraModel("c", 64, 40, K, np.zeros(5), np.eye(4))
        points = np.array([[0.0, 0.0, 5.0], [0.5, 0.2, 3.0]])
        project_to_pixels(points, np.eye(4), camera)  # compiled, or read from numba's cache
        try:
            with stop_on_signals():
                armed.append(True)
                project_to_pixels(points, np.eye(4), camera)
        except Terminated as stop:
            print("stopped by", stop)
        print("callback reached:", not armed)
    """
    result = _python(script)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert result.stdout.splitlines() == ["stopped by SIGTERM", "callback reached: True"]


def test_a_stop_turned_into_another_error_by_c_code_is_still_the_stop(inputs, monkeypatch):
    """Promise 4 when the signal lands inside C code that mishandles the exception.

    numba's wrapper of a compiled function calls back into Python; the stop raised there comes
    out as ``SystemError: CPUDispatcher(...) returned a result with an exception set``
    (``fewshot map`` printed it as an internal error in 2 of 100 runs stopped under load). An error
    while a stop is under way is reported as the stop.
    """
    from fewshot_seg.core.errors import Terminated
    from fewshot_seg.labels import stats

    def interrupted(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises here, at once
        except Terminated as stop:
            raise SystemError(
                "CPUDispatcher(<function f>) returned a result with an exception set"
            ) from stop
        raise AssertionError("no stop")

    monkeypatch.setattr(stats, "dataset_stats", interrupted)
    result = run_cli("stats", inputs["dataset"])
    assert result.code == 128 + signal.SIGTERM
    assert result.stderr.splitlines() == ["error: stopped by SIGTERM"]
    monkeypatch.setattr(stats, "dataset_stats", lambda *a, **k: 1 / 0)  # no stop: a bug
    result = run_cli("stats", inputs["dataset"])
    assert result.code == 1 and "internal error: ZeroDivisionError" in result.stderr


def test_only_a_pool_threads_report_during_a_stop_is_dropped(monkeypatch):
    """Promise 1 and 4: a stop's one line is not followed by a pool thread's traceback.

    Killing the workers of a Python 3.11 ProcessPoolExecutor can make its own threads report an
    error (its manager failing a future its queue feeder failed first). Such a report is dropped
    while a stop is under way; any other thread's, or any report at another time, is not.
    """
    import threading
    from concurrent.futures import process

    from fewshot_seg.core import parallel

    reported = []
    monkeypatch.setattr(parallel, "_previous_excepthook", lambda a: reported.append(a.thread))
    monkeypatch.setattr(parallel, "_main_pid", os.getpid())
    manager = object.__new__(process._ExecutorManagerThread)  # never started
    feeder, other = threading.Thread(name="QueueFeederThread"), threading.Thread(name="Thread-9")
    error = RuntimeError("dictionary changed size during iteration")
    for stopping in (True, False):
        monkeypatch.setattr(parallel, "_stopping", stopping)
        for thread in (manager, feeder, other):
            parallel._excepthook(threading.ExceptHookArgs((RuntimeError, error, None, thread)))
    assert reported == [other, manager, feeder, other]


def test_a_stale_temporary_of_a_dead_process_is_removed_by_the_next_run(inputs, tmp_path):
    """Promise 2 after SIGKILL.

    The temporaries of a dead pid (this host) are removed by the next run writing the same
    output; those of a live process or another host are kept.
    """
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "sparse"
    host = atomic._HOST
    stale_dir = tmp_path / f".sparse.tmp-{dead.pid}@{host}-abc123"
    stale_file = tmp_path / f".sparse.tmp-{dead.pid}@{host}-def456.csv"
    alive = tmp_path / f".sparse.tmp-{os.getppid()}@{host}-ghi789"
    remote = tmp_path / f".sparse.tmp-{dead.pid}@elsewhere.example-jkl012"
    other_output = tmp_path / f".other.tmp-{dead.pid}@{host}-mno345"
    for folder in (stale_dir, alive, remote, other_output):
        (folder / "labels").mkdir(parents=True)
        (folder / "labels" / "a.png").write_bytes(b"x" * 1000)
    stale_file.write_text("partial")
    result = run_cli("sparsify", inputs["dataset"], out)
    assert result.code == 0, result.stderr
    assert not stale_dir.exists() and not stale_file.exists()
    assert alive.exists() and remote.exists() and other_output.exists()


# --- Promise 3: outputs get the permissions of the umask, as a plain mkdir / open gives --------


@contextlib.contextmanager
def _umask(mask: int):
    previous = os.umask(mask)
    try:
        yield
    finally:
        os.umask(previous)


def _modes(root: Path) -> dict[str, set[str]]:
    """{"dirs": {modes}, "files": {modes}} of ``root`` and everything under it, as octal."""
    paths = [root, *root.rglob("*")] if root.is_dir() else [root]
    modes: dict[str, set[str]] = {"dirs": set(), "files": set()}
    for path in paths:
        modes["dirs" if path.is_dir() else "files"].add(oct(path.stat().st_mode & 0o777))
    return modes


@pytest.mark.slow
@pytest.mark.parametrize(
    ("mask", "folder", "file"), [(0o022, "0o755", "0o644"), (0o027, "0o750", "0o640")]
)
def test_every_written_file_and_folder_follows_the_umask(inputs, tmp_path, mask, folder, file):
    """Promise 3.

    Datasets, predictions, maps, reports and tables are 0644 / 0755 under umask 022 (0640 / 0750
    under 027), not the 0600 / 0700 of mkstemp / mkdtemp.
    """
    i = inputs
    commands = {
        "remap": ["remap", "yamaha", i["release"], tmp_path / "remap"],
        "sparsify": ["sparsify", i["dataset"], tmp_path / "sparse"],
        "eval": ["eval", i["checkpoint"], i["dataset"], "--out", tmp_path / "eval"],
        "predict": [
            "predict",
            i["checkpoint"],
            i["images"],
            "--out",
            tmp_path / "pred",
            "--save-probs",
            "--overlay",
        ],  # fmt: skip
        "map": ["map", i["log"], "--out", tmp_path / "map"],
        "stats": ["stats", i["dataset"], "--out", tmp_path / "composition.csv"],
        "show": ["show", i["dataset"], "--out", tmp_path / "show"],
        "export": ["export", i["checkpoint"], "--onnx", tmp_path / "model.onnx", "--no-check"],
        # A run folder: its checkpoints (safetensors writes them 0600 itself), state, CSVs.
        "train": [
            "train",
            "tiny",
            "--data",
            i["data_root"] / "train",
            "--out",
            tmp_path / "run",
            "--epochs",
            "1",
            "--set",
            "workers=0",
        ],  # fmt: skip
    }
    if mask != 0o022:  # one of each writer (a dataset, a map, a single file, a run) is enough
        commands = {k: v for k, v in commands.items() if k in ("remap", "map", "stats", "train")}
    with _umask(mask):
        for name, args in commands.items():
            result = run_cli(*args)
            assert result.code == 0, (name, result.stderr)
    outputs = sorted(tmp_path.iterdir())
    assert len(outputs) == len(commands)
    for output in outputs:
        modes = _modes(output)
        assert modes["files"] == {file}, (output, modes)
        assert modes["dirs"] <= {folder}, (output, modes)


def test_a_checkpoint_and_its_yaml_follow_the_umask(tmp_path):
    """Issue 31 item 1: safetensors made every checkpoint 0600, unreadable by the team."""
    with _umask(0o022):
        path = make_checkpoint(tmp_path / "run" / "checkpoints" / "best.safetensors")
    for written in (path, path.with_suffix(".yaml")):
        assert oct(os.stat(written).st_mode & 0o777) == "0o644", written


# --- Issue 18 item 8: progress readable off a terminal ------------------------------------------


def test_plain_progress_prints_a_line_per_tenth_only_for_long_commands():
    """Off a terminal.

    Nothing during the first PLAIN_AFTER_S, then a line each tenth of the work (or each
    PLAIN_EVERY_S when slow), with rate, ETA and status, and a closing line.
    """
    import io

    from fewshot_seg.cli import progress

    now = [0.0]
    quick = io.StringIO()
    bar = progress.PlainProgress("remap", quick, lambda: now[0])
    for done in range(1, 51):
        now[0] = done * 0.05  # 50 items in 2.5 s
        bar(done, 50)
    bar.finish()
    assert quick.getvalue() == ""

    now[0] = 0.0
    long = io.StringIO()
    bar = progress.PlainProgress("eval", long, lambda: now[0])
    for done in range(1, 101):
        now[0] = done * 0.5  # 100 items in 50 s
        bar(done, 100, "mIoU 40.0")
    bar.finish()
    lines = long.getvalue().splitlines()
    # First line at 5 s (item 10), then items 20, 30, ..., 90, and the closing one.
    assert lines[0] == "eval: 10/100 (10%), 2.0/s, elapsed 0:05, ETA 0:45, mIoU 40.0"
    assert [line.split()[1] for line in lines] == [f"{k}0/100" for k in range(1, 10)] + ["100/100"]
    assert lines[-1] == "eval: 100/100 (100%), 2.0/s, elapsed 0:50, mIoU 40.0"

    now[0] = 0.0
    slow = io.StringIO()
    bar = progress.PlainProgress("map", slow, lambda: now[0])
    for done in range(1, 5):
        now[0] = done * 70.0  # a tenth of 1000 items takes hours: a line per minute
        bar(done, 1000)
    assert len(slow.getvalue().splitlines()) == 4


def test_one_long_item_is_not_silence_off_a_terminal():
    """Issue 31 item 6: a one-frame map at full size printed nothing for 2 min 11 s.

    The clock's ticks print a line at PLAIN_AFTER_S and each PLAIN_EVERY_S without another,
    from the command's first call (0 done) on; a slow rate reads as seconds each, not 0.0/s.
    """
    import io

    from fewshot_seg.cli import progress

    now = [0.0]
    stream = io.StringIO()
    bar = progress.PlainProgress("map", stream, lambda: now[0])
    for t in (1.0, 3.0):  # checking its input: no call yet, no line
        now[0] = t
        bar.tick()
    bar(0, 1)  # the log is checked, the first (and only) scan starts
    for t in (4.9, 5.0, 30.0, 65.0, 100.0):
        now[0] = t
        bar.tick()
    now[0] = 131.0
    bar(1, 1)
    bar.finish()
    assert stream.getvalue().splitlines() == [
        "map: 0/1 (0%), elapsed 0:05",
        "map: 0/1 (0%), elapsed 1:05",
        "map: 1/1 (100%), 131.0 s each, elapsed 2:11",
    ]
    # A tick's line counts as its tenth's: the next call does not say it again.
    now[0] = 0.0
    stream = io.StringIO()
    bar = progress.PlainProgress("sparsify", stream, lambda: now[0])
    bar(13, 60)
    now[0] = 5.0
    bar.tick()
    now[0] = 5.2
    bar(14, 60)
    now[0] = 9.0
    bar(18, 60)
    assert [line.split()[1] for line in stream.getvalue().splitlines()] == ["13/60", "18/60"]


def test_map_rates_read_sensibly_for_short_and_slow_logs():
    """Issue 31 item 6: "0.0x real time" for a one-frame log (it lasts no time)."""
    from fewshot_seg.cli.mapping import map_rate_text

    assert map_rate_text(1, 131.2, 0.0) == "131.2 s/scan"  # one frame: no real-time factor
    assert map_rate_text(6, 10.5, 0.6) == "1.8 s/scan, 0.057x real time"
    assert map_rate_text(50, 2.0, 5.0) == "25.0 scans/s, 2.5x real time"
    assert map_rate_text(0, 1.0, 5.0) == "no scan fused"


@pytest.mark.slow
def test_map_reports_progress_before_its_first_scan(tmp_path, monkeypatch):
    """Issue 31 item 6: the bar (plain lines here) starts once the log is checked."""
    from fewshot_seg.cli import progress

    monkeypatch.setenv("FEWSHOT_PROGRESS", "plain")
    monkeypatch.setattr(progress, "PLAIN_AFTER_S", 0.0)
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    checkpoint = make_checkpoint(tmp_path / "tiny.safetensors")
    result = run_cli("map", log, "--out", tmp_path / "map", "--checkpoint", checkpoint)
    assert result.code == 0, result.stderr
    lines = result.stderr.splitlines()
    assert lines[0].startswith("map: 0/2 (0%), elapsed "), lines
    assert lines[-1].startswith("map: 2/2 (100%), ") and "real time" in lines[-1]


@pytest.mark.slow
def test_eval_map_remap_and_experiment_report_progress_off_a_terminal(
    inputs, tmp_path, monkeypatch
):
    """Through the real CLI (stderr is not a terminal here).

    Plain lines per command, eval's with its running mIoU, experiment's with the time since its
    start.
    """
    from fewshot_seg.cli import progress

    monkeypatch.setenv("FEWSHOT_PROGRESS", "auto")  # the default: plain lines off a terminal
    monkeypatch.setattr(progress, "PLAIN_AFTER_S", 0.0)
    i = inputs
    runs = {
        "eval": ["eval", i["checkpoint"], i["dataset"], "--out", tmp_path / "eval"],
        "map": ["map", i["log"], "--out", tmp_path / "map"],
        "remap": ["remap", "yamaha", i["release"], tmp_path / "remap", "--workers", "1"],
    }
    for name, args in runs.items():
        result = run_cli(*args)
        assert result.code == 0, result.stderr
        # (eval warns that the untrained checkpoint learned nothing: not progress)
        lines = [line for line in result.stderr.splitlines() if not line.startswith("warning: ")]
        assert lines and all(line.startswith(f"{name}: ") for line in lines), lines
        assert "(100%)" in lines[-1] and re.search(r"(/s| s each), elapsed ", lines[-1])
        if name == "eval":
            assert "mIoU " in lines[-1]
    result = run_cli(
        "experiment", i["config"], "--data-root", i["data_root"], "--out", tmp_path / "exp"
    )
    assert result.code == 0, result.stderr
    steps = [line for line in result.stderr.splitlines() if line.startswith("experiment [")]
    assert any(": few_n2_seed0: training" in line for line in steps), result.stderr
    assert any(": few_n2_seed0: mIoU" in line for line in steps), result.stderr


def test_fewshot_progress_chooses_the_progress_output(inputs, tmp_path, monkeypatch):
    """FEWSHOT_PROGRESS=none silences progress; an unknown value is a one-line error."""
    from fewshot_seg.cli import progress

    monkeypatch.setattr(progress, "PLAIN_AFTER_S", 0.0)
    args = ["stats", inputs["dataset"]]
    monkeypatch.setenv("FEWSHOT_PROGRESS", "plain")
    result = run_cli("sparsify", inputs["dataset"], tmp_path / "a", "--workers", "1")
    assert result.code == 0 and "sparsify: 2/2 (100%)" in result.stderr.splitlines()[-1]
    monkeypatch.setenv("FEWSHOT_PROGRESS", "none")
    result = run_cli("sparsify", inputs["dataset"], tmp_path / "b", "--workers", "1")
    assert result.code == 0 and result.stderr == ""
    monkeypatch.setenv("FEWSHOT_PROGRESS", "loud")
    result = run_cli("sparsify", inputs["dataset"], tmp_path / "c")
    assert_one_line_error(result, "FEWSHOT_PROGRESS", "auto, bar, plain, none")
    assert run_cli(*args).code == 0  # stats draws no progress: unaffected


def test_a_signal_during_the_overwrite_swap_waits_for_both_renames(tmp_path, monkeypatch):
    """Promise 3 under a signal.

    SIGTERM arriving between moving the old output aside and renaming the new one into place is
    held until both are done: the new output is there (never neither, with the old one under a
    temporary's name for the next run to delete).
    """
    from fewshot_seg.core.errors import Terminated
    from fewshot_seg.core.parallel import stop_on_signals

    dst = tmp_path / "out"
    with atomic.atomic_directory(dst) as tmp:
        (tmp / "v").write_text("old")
    real_replace = os.replace
    calls = []

    def replace(src, target):
        real_replace(src, target)
        calls.append(target)
        if len(calls) == 1:  # the old output has just been moved aside
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with stop_on_signals(), pytest.raises(Terminated):
        with atomic.atomic_directory(dst, overwrite=True) as tmp:
            (tmp / "v").write_text("new")
    assert len(calls) == 2
    assert (dst / "v").read_text() == "new"
    assert _temporaries(tmp_path) == []
