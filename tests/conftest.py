"""Shared test helpers: the real data in ../shared (skipping when absent) and a CLI runner."""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from filelock import FileLock
from hypothesis import settings

# CI must not be flaky: there the property tests draw the same examples on every run (a
# failing one is still printed with its seed); elsewhere they explore.
settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]

# Progress lines depend on the machine's speed (a slow run prints them before its error
# line): the suite turns them off, and tests/test_promises.py checks them explicitly.
os.environ.setdefault("FEWSHOT_PROGRESS", "none")
SHARED = Path(os.environ.get("FEWSHOT_SHARED", REPO.parent / "shared"))


def _share_the_cores_between_workers() -> None:
    """Under pytest-xdist (``make test`` runs one worker per core), each worker's share.

    Two workers each running torch, OpenMP or BLAS on every core oversubscribe the CPU (a
    two-thread training beside another ran 4x slower than two one-thread ones on the 2-core
    machine). The thread variables are set only where the user left them unset, so that
    ``OMP_NUM_THREADS=1 make test`` still tests one thread; commands the tests start in
    subprocesses inherit them.
    """
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers <= 1:
        return
    share = str(max(1, (os.cpu_count() or 1) // workers))
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(name, share)
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


_share_the_cores_between_workers()


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or skip the test when it is absent (as on a user's machine)."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data absent: {path}")
    return path


def tree_digest(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root`` by relative path.

    To show a folder unchanged, or two generated folders identical.
    """
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def ycor_root() -> Path:
    """The full YCOR v0 release: ``{train,valid}/iid*/{rgb.jpg,labels.png}``."""
    return shared_path("datasets", "ycor", "yamaha_v0")


@pytest.fixture
def rellis_example() -> Path:
    """The 4-frame RELLIS-3D image example (pylon_camera_node + label ids)."""
    return shared_path("datasets", "rellis3d", "image_example")


@pytest.fixture
def rellis_frame() -> Path:
    """The synchronised RELLIS-3D frame 000104 (scan, image, label, calibration)."""
    return shared_path("datasets", "rellis3d", "sync_frame_000104")


@pytest.fixture
def segmenter_fixture() -> Path:
    """A miniature original Segmenter release with reference inputs and logits."""
    return shared_path("fixtures", "segmenter_original")


def made_once(tmp_path_factory, name: str, make: Callable[[Path], None]) -> Path:
    """``root/name``, made by ``make(path)`` once for the whole run, every xdist worker included.

    Under pytest-xdist each worker has a session of its own, so a session fixture would be
    built once per worker; the workers share the parent of their base temporary folders, and
    a file lock there lets the first one build while the others wait and then reuse it
    (pytest-xdist's documented recipe). Without xdist it is the session's own folder. What is
    made is an input of the tests that use it: none may change it.
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = root / "made_once" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path) + ".lock"):
        if not (path.parent / f"{name}.done").is_file():
            if path.exists():  # a worker stopped while making it
                shutil.rmtree(path)
            make(path)
            (path.parent / f"{name}.done").touch()
    return path


@pytest.fixture(scope="session")
def ycor_remapped(tmp_path_factory) -> tuple[Path, Path]:
    """(YCOR root, its train split remapped to offroad6), made once per test run."""
    from fewshot_seg.labels.remap import RemapOptions, remap_dataset

    root = shared_path("datasets", "ycor", "yamaha_v0")
    options = RemapOptions(keep_splits=("train",))
    remap = lambda dst: remap_dataset("yamaha", root, dst, options=options)  # noqa: E731
    return root, made_once(tmp_path_factory, "ycor_offroad6", remap)


#: Options of `fewshot synth log` that keep a generated log small enough for tests.
SYNTH_SMALL = ["--size", "128x96", "--azimuth-steps", "450"]


@pytest.fixture(scope="session")
def popup_log(tmp_path_factory) -> Path:
    """A small synthetic `popup` log (rock behind a bush, then a reverse), made once."""
    return made_once(tmp_path_factory, "popup_log", _make_popup_log)


def _make_popup_log(out: Path) -> None:
    result = run_cli(
        "synth", "log", out, "--scenario", "popup", "--biome", "chaparral",
        "--seed", "0", "--rate", "2.5", *SYNTH_SMALL,
    )  # fmt: skip
    assert result.code == 0, result.stderr


SURVEY_BIOMES = ("desert", "forest")  # (seen, novel)


@pytest.fixture(scope="session")
def survey_log(tmp_path_factory) -> Path:
    """A small synthetic `survey` log, made once.

    Two desert popups (a reverse each, an intervention in the first) then a forest drive (the
    novel segment).
    """
    return made_once(tmp_path_factory, "survey_log", _make_survey_log)


def _make_survey_log(out: Path) -> None:
    seen, novel = SURVEY_BIOMES
    result = run_cli(
        "synth", "log", out, "--scenario", "survey", "--biome", seen, "--novel-biome", novel,
        "--seed", "0", "--rate", "2.5", *SYNTH_SMALL,
    )  # fmt: skip
    assert result.code == 0, result.stderr


@dataclass
class CliResult:
    code: int
    stdout: str
    stderr: str


def run_cli(*args: str | os.PathLike[str]) -> CliResult:
    """Run ``fewshot ARGS`` in this process; return its exit code and output.

    It goes through the real entry point, error handling included.
    """
    from fewshot_seg.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return CliResult(code, out.getvalue(), err.getvalue())


@pytest.fixture
def cli():
    """The :func:`run_cli` helper as a fixture."""
    return run_cli


def assert_one_line_error(result: CliResult, *fragments: str) -> None:
    """Exit 2 with exactly one ``error: <path>: <what>`` line naming every fragment."""
    assert result.code == 2, (result.code, result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


sys.path.insert(0, str(REPO / "tests"))


@pytest.fixture
def one_torch_thread():
    """One torch thread for a test, restored afterwards (``pytest.mark.usefixtures``).

    The tiny models of these tests run fastest on one thread (the CI machine has 2 cores,
    shared).
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
