"""``.npy`` reads from several threads at once (CPython gh-106905 on the tested Python)."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.npy import read_npy


class _Finalized:
    """Garbage in a reference cycle whose finalizer runs Python code.

    A collection that starts inside ``ast.parse`` runs it there, and the interpreter may
    switch threads in it: the event that corrupts the shared depth counter.
    """

    def __init__(self) -> None:
        self.me = self

    def __del__(self) -> None:
        sum(range(50))


@pytest.fixture
def rapid_thread_switches() -> Iterator[None]:
    """Threads switch as often as the interpreter allows (the race shows in a second)."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(interval)


def _first_system_error(load: Callable[[], object], threads: int, iterations: int) -> str | None:
    """Run ``load`` in ``threads`` threads, making cyclic garbage; the first SystemError."""
    errors: list[str] = []
    stop = threading.Event()

    def work() -> None:
        for _ in range(iterations):
            if stop.is_set():
                return
            try:
                load()
            except SystemError as exc:
                errors.append(str(exc))
                stop.set()
                return
            [_Finalized() for _ in range(5)]

    workers = [threading.Thread(target=work) for _ in range(threads)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    return errors[0] if errors else None


def test_threads_read_arrays_without_the_ast_race(tmp_path: Path, rapid_thread_switches) -> None:
    path = tmp_path / "probs.npy"
    np.save(path, np.zeros((3, 4, 5), np.float16))
    # The control: numpy's own reader in the same harness. Where it does not fail, this
    # Python has no race to show.
    bare = _first_system_error(lambda: np.load(path, mmap_mode="r"), threads=4, iterations=3000)
    if bare is None:
        pytest.skip("np.load raced without error here: this Python has the fix of gh-106905")
    assert "recursion depth mismatch" in bare
    mapped = _first_system_error(lambda: read_npy(path, mmap=True), threads=4, iterations=1500)
    assert mapped is None
    assert _first_system_error(lambda: read_npy(path), threads=4, iterations=500) is None


def test_read_npy_returns_the_stored_array(tmp_path: Path) -> None:
    path = tmp_path / "a.npy"
    stored = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    np.save(path, stored)
    for mmap in (False, True):
        array = read_npy(path, mmap=mmap)
        assert array.dtype == np.float32 and np.array_equal(array, stored)
    assert not read_npy(path, mmap=True).flags.writeable


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"not an array", "not a readable .npy file"), (None, "no such file")],
)
def test_read_npy_names_the_file_it_cannot_read(tmp_path: Path, content, message) -> None:
    path = tmp_path / "bad.npy"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FewshotError, match=message) as caught:
        read_npy(path)
    assert str(path) in str(caught.value)


def test_read_npy_refuses_pickled_objects(tmp_path: Path) -> None:
    path = tmp_path / "objects.npy"
    np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FewshotError, match="not a readable .npy file"):
        read_npy(path)
