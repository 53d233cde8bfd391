"""Process pools for per-file work (decode, transform, encode), in one place.

Forking a parent that has already started torch's thread pools can deadlock the child, so a
pool made after torch is imported uses the ``spawn`` start method; otherwise ``fork``, which
starts workers without re-importing anything.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """Processes to use: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def process_pool(
    workers: int,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor with a start method that is safe for this parent process."""
    method = "spawn" if "torch" in sys.modules or sys.platform != "linux" else "fork"
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context(method),
        initializer=initializer,
        initargs=initargs,
    )


def parallel_map(
    function: Callable[[T], R],
    items: Iterable[T],
    workers: int = 0,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> Iterator[R]:
    """``map(function, items)`` over a process pool, results in input order.

    With one worker (or one item) it runs in this process, which keeps tests and debugging
    simple. ``function`` and ``items`` must be picklable. Pending work is cancelled when the
    consumer stops early or an item raises.
    """
    items = list(items)
    workers = workers or default_workers()
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        yield from map(function, items)
        return
    chunk = max(1, min(16, len(items) // (workers * 8)))
    pool = process_pool(workers, initializer, initargs)
    try:
        yield from pool.map(function, items, chunksize=chunk)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
