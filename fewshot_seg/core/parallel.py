"""Process pools for per-file work (decode, transform, encode), and how they stop, in one place.

Forking a parent that has already started torch's thread pools can deadlock the child, so a
pool made after torch is imported starts its workers from a fork server
(:func:`worker_context`): a clean process, started once per command, that imports torch (and
timm, when the parent has it) before it forks any worker, so a worker starts in milliseconds
where a spawned one imported them again (about 10 s of CPU on a 2-core machine). Otherwise
``fork``, which starts workers without re-importing anything.

Stopping: a command stopped by SIGINT, SIGTERM or SIGHUP (:func:`stop_on_signals`, done by
the CLI) first kills its pool workers, so that none keeps writing into a temporary folder
that is being removed, then unwinds (the atomic writers remove their temporaries) and exits
128 + the signal. Workers ignore SIGINT and die on SIGTERM / SIGHUP (the parent alone
decides; under ``nohup`` they keep ignoring SIGHUP, as the parent does), and on Linux they are
killed when their parent dies, even by SIGKILL: no orphan keeps running.

The signal handler runs wherever the main thread is, also inside the executor's own code, so
it does no more than kill the worker processes (no lock of the executor: ``submit`` holds
one, and shutting the pool down from the handler deadlocked there) and raise; the pool is shut
down as the stop unwinds. Work is submitted with stop signals held, as submitting forks the
workers: an exception raised inside ``os.fork``'s at-fork hooks is printed and lost. Once its
workers are killed, only the pool's manager thread settles its futures (fails them with
BrokenProcessPool): in Python 3.11 a future cancelled meanwhile by the main thread makes that
thread print a traceback (InvalidStateError), so nothing here cancels a future of a stopped
pool, and a report of the pool's own threads while a stop is under way is dropped (3.11 has
other such races between them, e.g. the queue feeder failing a future as the manager does).
numba-compiled functions run with stop signals held too (:func:`compiled_call`): their
wrapper calls back into Python, and a stop raised there became a SystemError or a crash. An
error raised all the same while a stop unwinds is that stop (:func:`stop_under_way`).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.forkserver
import os
import signal
import sys
import threading
import weakref
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, TypeVar

from fewshot_seg.core.errors import Terminated

T = TypeVar("T")
R = TypeVar("R")

#: The signals a command stops on: Ctrl-C, `kill` / `docker stop` / a scheduler, a dropped
#: terminal or SSH session.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

_live_pools: weakref.WeakSet[ProcessPoolExecutor] = weakref.WeakSet()
_main_pid = os.getpid()
_stopping = False
_stop: Terminated | None = None  # the stop under way, once a signal started one
_held: list[int] = []  # stop signals that arrived inside stop_signals_held()
_hold_depth = 0


def default_workers() -> int:
    """Processes to use: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int) -> int:
    """Torch / OpenMP threads for each of ``workers`` processes: an even share of the cores.

    On a small CPU two one-thread processes beat one two-thread one, whose threads spend
    their time waiting for each other (docs/training.md), so the cores are split, not shared.
    """
    return max(1, default_workers() // max(1, workers))


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGKILL to this worker when its parent dies."""
    if sys.platform != "linux":
        return
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


#: What a fork server imports before it forks workers, where the parent has imported it: the
#: costly imports (torch pulls numpy; timm pulls torchvision and torch._dynamo). Nothing that
#: starts threads at import (OpenCV, numba's threading layer): the server must fork cleanly.
FORK_SERVER_PRELOAD = ("torch", "timm")


def worker_context() -> multiprocessing.context.BaseContext:
    """The start method for worker processes of this process (pools and data loaders).

    ``fork`` while torch is not imported (nothing to re-import, no thread pool to inherit);
    once it is, the ``forkserver`` with :data:`FORK_SERVER_PRELOAD` (the server is started
    here, once, from a clean interpreter, and is shared by every pool of the process);
    ``spawn`` off Linux. A fork server's workers inherit the server's environment, not this
    process's: :func:`process_pool` passes its environment, umask and signal mask on.

    The server and multiprocessing's resource tracker start with SIGHUP blocked: a dropped
    terminal sends SIGHUP to the whole process group, and a tracker killed by it is
    relaunched by the command's own clean-up, which then prints a warning and tracebacks of
    the semaphores it no longer knows. The command alone decides on its stop; the two end
    with it (they read EOF on its pipes).
    """
    if sys.platform != "linux":
        return multiprocessing.get_context("spawn")
    if "torch" not in sys.modules:
        return multiprocessing.get_context("fork")
    context = multiprocessing.get_context("forkserver")
    # Read when the server starts; a no-op once it runs.
    context.set_forkserver_preload([name for name in FORK_SERVER_PRELOAD if name in sys.modules])
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
    try:
        multiprocessing.forkserver.ensure_running()  # the resource tracker, then the server
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)
    return context


def _umask() -> int:
    """This process's umask, read without setting it where Linux shows it."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


ParentState = tuple[dict[str, str], int, frozenset[int]]
"""A parent's environment, umask and blocked signals (:func:`parent_state`)."""


def parent_state(environ: Mapping[str, str] | None = None) -> ParentState:
    """What a spawned worker inherits from this process and a fork server's does not.

    Args:
        environ: the environment the worker is to have (default: this process's).

    Returns:
        ``(environment, umask, blocked signals)``, for :func:`take_parent_state`.
    """
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    environ = os.environ if environ is None else environ
    return dict(environ), _umask(), frozenset(int(s) for s in blocked)


def take_parent_state(state: ParentState) -> None:
    """A fork server's worker: the parent's environment, umask and signal mask, as spawn gives.

    (The working directory and ``sys.path`` are the parent's already: multiprocessing sends
    them. The server's own SIGHUP block, :func:`worker_context`, is not the parent's.) The
    thread count torch read from the server's environment is set again.
    """
    environ, mask, blocked = state
    os.environ.clear()
    os.environ.update(environ)
    os.umask(mask)
    signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    if "torch" in sys.modules and environ.get("OMP_NUM_THREADS", "").isdigit():
        import torch

        torch.set_num_threads(max(1, int(environ["OMP_NUM_THREADS"])))


def _worker_start(
    initializer: Callable[..., None] | None,
    initargs: tuple[Any, ...],
    parent: ParentState | None = None,
) -> None:
    if parent is not None:
        take_parent_state(parent)
    # A forked worker inherits the parent's Python handlers: a worker raising on SIGTERM
    # would report it as a task's error. The parent stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if not ignored_on_purpose(signal.SIGHUP):  # under nohup the whole command ignores it
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
    _die_with_parent()
    if initializer is not None:
        initializer(*initargs)


def process_pool(
    workers: int,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor with a start method safe for this parent process.

    Its workers are killed by :func:`stop_workers` (and by a stop signal).
    """
    context = worker_context()
    parent = parent_state() if context.get_start_method() == "forkserver" else None
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_worker_start,
        initargs=(initializer, initargs, parent),
    )
    _live_pools.add(pool)
    return pool


def _kill_processes(pools: list[ProcessPoolExecutor]) -> None:
    """Terminate the worker processes of ``pools`` and wait for them (SIGKILL after 10 s).

    Processes only: no lock of the executor is taken, so a signal handler may call it.
    ProcessPoolExecutor has no public way to stop a running task before Python 3.14
    (``terminate_workers``): its processes are terminated directly.
    """
    processes = [
        process
        for pool in pools
        for process in list((getattr(pool, "_processes", None) or {}).values())
    ]
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=10)
            if process.is_alive():  # not even SIGTERM: the pool must not wait for it
                process.kill()
                process.join(timeout=10)


def stop_workers(pool: ProcessPoolExecutor | None = None) -> None:
    """Kill the worker processes of ``pool`` (default: of every live pool), then shut it down.

    Not from a signal handler (see the module docstring). Its futures are left to the pool's
    manager thread, which fails those not done with BrokenProcessPool before it ends.
    """
    pools = [pool] if pool is not None else list(_live_pools)
    _kill_processes(pools)
    for each in pools:
        each.shutdown(wait=True)
        _live_pools.discard(each)


def _pool_thread(thread: threading.Thread | None) -> bool:
    """Whether ``thread`` is one of a ProcessPoolExecutor's own (its manager, a queue feeder)."""
    from concurrent.futures import process

    manager = getattr(process, "_ExecutorManagerThread", ())
    return isinstance(thread, manager) or getattr(thread, "name", "") == "QueueFeederThread"


_previous_excepthook = threading.excepthook


def _excepthook(args: threading.ExceptHookArgs) -> None:
    """Drop a pool thread's report while a stop kills its workers; else the previous hook."""
    if _stopping and os.getpid() == _main_pid and _pool_thread(args.thread):
        return
    _previous_excepthook(args)


def stop_under_way() -> Terminated | None:
    """The stop a signal started in this command, or None.

    An error raised while it unwinds is that stop: C code the stop's exception interrupts may
    turn it into another one. numba's wrapper of a compiled function, for one, then reports
    ``SystemError: CPUDispatcher(...) returned a result with an exception set``.
    """
    return _stop if os.getpid() == _main_pid else None


def _on_stop_signal(signum: int, frame: object) -> None:
    global _stopping, _stop
    if os.getpid() != _main_pid:  # a forked child not yet in _worker_start
        os._exit(128 + signum)
    if _stopping:  # a second signal must not interrupt the clean-up of the first
        return
    if _hold_depth:
        _held.append(signum)
        return
    _stopping, _stop = True, Terminated(signum)
    _kill_processes(list(_live_pools))
    raise Terminated(signum)


def ignored_on_purpose(signum: int) -> bool:
    """Whether SIGHUP is ignored (the command was started with ``nohup``).

    Such a command keeps ignoring it: handlers that come and go (this module's, training's
    pre-emption) must skip it.
    """
    return signum == signal.SIGHUP and signal.getsignal(signum) == signal.SIG_IGN


def is_command_stop_handler(handler: object) -> bool:
    """Whether ``handler`` is the one :func:`stop_on_signals` installs.

    Code that installs its own handlers for a while (training's pre-emption) and chains to the
    previous one must not chain to this, which would turn a clean stop into :class:`Terminated`.
    """
    return handler is _on_stop_signal


@contextlib.contextmanager
def stop_signals_held() -> Iterator[None]:
    """Hold a stop signal back until the block is done, then act on it.

    For a few renames that must not be parted, the start of a pool and compiled code. A signal
    mask would not do: another thread may take it. Only the main thread's blocks hold: the
    handler runs in it alone, and another thread must not be the one to act on the signal.
    """
    global _hold_depth
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _hold_depth += 1
    try:
        yield
    finally:
        _hold_depth -= 1
        if not _hold_depth and _held:
            signum = _held[0]
            _held.clear()
            _on_stop_signal(signum, None)


def compiled_call(function: Callable[..., R], *args: Any) -> R:
    """``function(*args)`` for a numba-compiled function, with stop signals held.

    numba's wrapper calls back into Python (to box the arrays a function returns): the stop
    raised there made it report ``SystemError: CPUDispatcher(...) returned a result with an
    exception set``, or crash with SIGSEGV, leaving the temporaries behind. Held, the stop
    comes once the call is done.
    """
    with stop_signals_held():
        return function(*args)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGINT, SIGTERM and SIGHUP into :class:`~fewshot_seg.core.errors.Terminated`.

    While inside, the signal raises it in the main thread after killing the pool workers (see
    the module docstring); the previous handlers are restored on the way out. Leaving after a
    stop shuts down every pool still live (a pool whose results were being consumed when the
    stop came is only closed with its generator, which the stop's traceback keeps alive): its
    manager thread must not still be ending as the interpreter exits, when Python 3.11's exit
    hook writes to the pipe that thread closes (``OSError: Bad file descriptor``).
    """
    global _main_pid, _stopping, _stop, _previous_excepthook
    _main_pid, _stopping, _stop = os.getpid(), False, None
    _held.clear()
    previous = {}
    for signum in STOP_SIGNALS:
        if ignored_on_purpose(signum):
            continue
        with contextlib.suppress(ValueError):  # not the main thread: handlers stay as they are
            previous[signum] = signal.signal(signum, _on_stop_signal)
    hook = threading.excepthook
    if hook is not _excepthook:  # still installed after an earlier stop in this process
        _previous_excepthook = hook
    threading.excepthook = _excepthook
    try:
        yield
    finally:
        if _stopping:
            stop_workers()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if not _stopping:  # else a pool's threads may still be ending as the command exits
            threading.excepthook = hook


def parallel_map(
    function: Callable[[T], R],
    items: Iterable[T],
    *,
    workers: int = 0,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> Iterator[R]:
    """``map(function, items)`` over a process pool, results in input order.

    With one worker (or one item) it runs in this process, which keeps tests and debugging
    simple. ``function`` and ``items`` must be picklable. When the consumer stops early or
    an item raises, pending work is cancelled and the running items are waited for (so no
    worker writes into an output being removed); on a stop signal the workers are killed.
    """
    items = list(items)
    workers = workers or default_workers()
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        yield from map(function, items)
        return
    size = max(1, min(16, len(items) // (workers * 8)))
    chunks = [items[start : start + size] for start in range(0, len(items), size)]
    pool = process_pool(workers, initializer, initargs)
    try:
        # Submitting forks the workers and holds the pool's lock: a stop waits for it.
        with stop_signals_held():
            futures: list[Future[list[R]]] = [pool.submit(_map_chunk, function, c) for c in chunks]
        futures.reverse()
        while futures:  # each result is let go once consumed
            yield from futures.pop().result()
    finally:
        try:
            if not _stopping:
                # Finished, an error or the consumer stopped early: the pool cancels what is
                # pending (in its manager thread, never here); the running items are waited for.
                pool.shutdown(wait=True, cancel_futures=True)
        finally:
            if _stopping:  # before or while the shutdown above
                stop_workers(pool)
            _live_pools.discard(pool)


def _map_chunk(function: Callable[[T], R], chunk: list[T]) -> list[R]:
    return [function(item) for item in chunk]
