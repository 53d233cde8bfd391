"""Stopping a run cleanly on a signal.

SIGTERM, SIGINT, SIGHUP (a dropped SSH session; left ignored under ``nohup``), SIGUSR1 (SLURM's
``--signal=USR1@90`` warning) and SIGUSR2 (submitit's pre-emption signal).

The handler only records the signal; the training loop looks at the record after each
optimizer step (a Python attribute read, nothing per step on a single process), writes a
mid-epoch training state and raises :class:`Preempted`, which the CLI turns into exit code
128 + signal number. A second SIGINT (an impatient Ctrl-C) interrupts at once.

Handlers that were installed before (submitit's requeueing handler of a cluster job) are
called after the state is written, so a scheduler's own pre-emption logic still runs and
the requeued job resumes from that state.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

STOP_SIGNALS = tuple(
    getattr(signal, name)
    for name in ("SIGTERM", "SIGINT", "SIGHUP", "SIGUSR1", "SIGUSR2")
    if hasattr(signal, name)
)


class Preempted(Exception):
    """A signal stopped the run after a mid-epoch state was written (exit 128 + signum)."""

    def __init__(self, signum: int, where: str) -> None:
        super().__init__(signum, where)
        self.signum = signum
        self.where = where

    @property
    def exit_code(self) -> int:
        """The process exit status: 128 + the signal's number, as a shell reports it."""
        return 128 + self.signum

    def __str__(self) -> str:
        name = signal.Signals(self.signum).name
        return f"{self.where}: stopped by {name}; the state is saved (--resume continues it)"


class StopRequests:
    """Record stop signals while a run trains; restore the previous handlers afterwards.

    Use as a context manager around the training; ``signum`` is the first signal received
    (None while none was). Outside the main thread (where Python cannot install handlers)
    nothing is installed and the run simply never sees a request.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequests:
        from fewshot_seg.core.parallel import ignored_on_purpose

        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                if ignored_on_purpose(signum):
                    continue
                self._previous[signum] = signal.signal(signum, self._record)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def _record(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # the second Ctrl-C: stop now
        if self.signum is None:
            self.signum = signum

    def chain(self) -> None:
        """Run the handler that was installed before ours for the received signal.

        That is a scheduler's requeue logic; default and ignore dispositions are left alone.
        """
        from fewshot_seg.core.parallel import is_command_stop_handler

        if self.signum is None:
            return
        previous: Callable[[int, FrameType | None], Any] | Any = self._previous.get(self.signum)
        if is_command_stop_handler(previous):
            return  # the command's own handler: Preempted already ends the command with 128+N
        if callable(previous) and previous is not signal.default_int_handler:
            previous(self.signum, None)


def kill_point_for_tests(point: str, rank: int = 0, run: os.PathLike[str] | None = None) -> None:
    """Tests only: SIGKILL (or another signal) this process at a named point of the run.

    ``FEWSHOT_TEST_KILL=point:N[:rank[:SIGNAL]]`` sends the signal (default KILL) to this
    process the N-th time it reaches ``point`` (on that rank; ``*`` or omitted: any rank),
    on the first attempt of an elastic group only (``TORCHELASTIC_RESTART_COUNT`` 0), so
    that a restarted group can finish. A real ``os.kill``: with SIGKILL nothing of the
    process's own clean-up runs. Points: ``created`` (the run folder is in place),
    ``step`` (after an optimizer step), ``metrics`` (the epoch's row is written),
    ``checkpoint`` (``last.safetensors`` is written), ``state`` (``state.pt`` is written).
    ``FEWSHOT_TEST_KILL_RUN=NAME`` limits it to the run folder named NAME (one run of a grid).
    """
    spec = os.environ.get("FEWSHOT_TEST_KILL")
    if not spec or os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") != "0":
        return
    only = os.environ.get("FEWSHOT_TEST_KILL_RUN")
    if only and (run is None or os.path.basename(os.fspath(run)) != only):
        return
    parts = spec.split(":")
    if parts[0] != point or (len(parts) > 2 and parts[2] not in ("*", str(rank))):
        return
    _KILL_COUNTS[point] = _KILL_COUNTS.get(point, 0) + 1
    if _KILL_COUNTS[point] == int(parts[1]):
        name = parts[3] if len(parts) > 3 else "KILL"
        os.kill(os.getpid(), getattr(signal, f"SIG{name}"))


_KILL_COUNTS: dict[str, int] = {}
