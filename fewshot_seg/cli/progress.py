"""Progress of long commands, on stderr (stdout stays the command's result).

On a terminal: a rich bar. Elsewhere (nohup, CI, SLURM, a pipe), where a redrawn bar is noise
or invisible until the end, a command that has run for :data:`PLAIN_AFTER_S` prints plain
lines: one each time another tenth of the work is done or :data:`PLAIN_EVERY_S` have passed
(also while one long item is under way: a clock thread keeps them coming), and one at the
end. Quick commands print none, so the stderr of a command that fails early is still its
one ``error:`` line; a long one that fails ends with that line.

A line reads ``eval: 40/145 (28%), 3.1/s, elapsed 0:13, ETA 0:34, mIoU 41.2``; below one item
a second, the rate reads ``12.5 s each``.

The environment variable ``FEWSHOT_PROGRESS`` overrides the choice: ``auto`` (the default,
as above), ``bar``, ``plain`` or ``none`` (the test suite uses ``none``: lines that depend
on the machine's speed would make its stderr checks flaky).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from fewshot_seg.core.errors import FewshotError

#: The values of the ``FEWSHOT_PROGRESS`` environment variable.
PROGRESS_MODES = ("auto", "bar", "plain", "none")

#: Off a terminal, no line before the command has run this long (s).
PLAIN_AFTER_S = 5.0
#: Off a terminal, a line at least this often (s) while the work goes on.
PLAIN_EVERY_S = 60.0


def clock_text(seconds: float) -> str:
    """``m:ss`` (or ``h:mm:ss``) of a duration in seconds."""
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def rate_text(done: int, seconds: float, unit: str = "") -> str:
    """``3.1/s`` (``3.1 scans/s``) or, below one a second, ``12.5 s each`` (``12.5 s/scan``).

    A slow rate as items per second would read ``0.0/s``.
    """
    rate = done / max(seconds, 1e-9)
    if rate >= 1:
        return f"{rate:.1f} {unit}s/s" if unit else f"{rate:.1f}/s"
    return f"{1 / rate:.1f} s/{unit}" if unit else f"{1 / rate:.1f} s each"


class PlainProgress:
    """The ``progress(done, total, status="")`` callback of a command off a terminal.

    Args:
        description: the command, the start of every line.
        stream: where lines go (default: ``sys.stderr`` at each line).
        clock: seconds, monotonic (a parameter so tests can drive time).
    """

    def __init__(
        self,
        description: str,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.description = description
        self.stream = stream
        self.clock = clock
        self.start = clock()
        self.last_line = -float("inf")
        self.last_tenth = -1
        self.printed = 0
        self.called = False
        self.state: tuple[int, int | None, str] = (0, None, "")
        self._lock = threading.Lock()

    def __call__(self, done: int, total: int | None, status: str = "") -> None:
        """Record ``done`` of ``total`` (None: unknown) and print a line when one is due."""
        with self._lock:
            self.state = (done, total, status)
            self.called = True
            now = self.clock()
            if now - self.start < PLAIN_AFTER_S:
                return
            tenth = (10 * done // total) if total else -1
            if tenth > self.last_tenth or now - self.last_line >= PLAIN_EVERY_S:
                if total and done >= total:
                    return  # the last line is the one at the end (:meth:`finish`)
                self._line(now)
                self.last_tenth = max(self.last_tenth, tenth)

    def tick(self) -> None:
        """The clock's turn: a line when none came for a while, though no item ended.

        The first at :data:`PLAIN_AFTER_S`, then one each :data:`PLAIN_EVERY_S` without
        another, so that one long item (a one-frame map at full resolution) is not silence.
        Nothing before the command's first call: until then it is checking its input.
        """
        with self._lock:
            now = self.clock()
            done, total, _ = self.state
            if not self.called or now - self.start < PLAIN_AFTER_S:
                return
            if total and done >= total:
                return
            if now - self.last_line >= PLAIN_EVERY_S:
                self._line(now)
                if total:  # the tenth it reached is said: the next call need not repeat it
                    self.last_tenth = max(self.last_tenth, 10 * done // total)

    def finish(self) -> None:
        """The closing line, when any line was printed (a long command)."""
        if self.printed and self.state[0]:
            self._line(self.clock())

    def text(self, now: float) -> str:
        """The text of a progress line at time ``now``."""
        done, total, status = self.state
        elapsed = max(now - self.start, 1e-9)
        parts = [f"{done}/{total} ({100 * done / total:.0f}%)" if total else f"{done}"]
        if done:
            parts.append(rate_text(done, elapsed))
        parts.append(f"elapsed {clock_text(elapsed)}")
        if total and 0 < done < total:
            parts.append(f"ETA {clock_text(elapsed * (total - done) / done)}")
        if status:
            parts.append(status)
        return f"{self.description}: " + ", ".join(parts)

    def _line(self, now: float) -> None:
        stream = self.stream or sys.stderr
        print(self.text(now), file=stream, flush=True)
        self.last_line = now
        self.printed += 1


def _with_notice(
    callback: Callable[..., None], notice: str | None, say: Callable[[str], None]
) -> Callable[..., None]:
    """``callback`` that first says ``notice`` (once, at the first call)."""
    if notice is None:
        return callback
    pending = [notice]

    def first_notice(done: int, total: int | None, status: str = "") -> None:
        if pending:
            say(pending.pop())
        callback(done, total, status)

    return first_notice


@contextlib.contextmanager
def progress_bar(description: str, notice: str | None = None) -> Iterator[Callable[..., None]]:
    """Yield a ``progress(done, total, status="")`` callback.

    A rich bar on a terminal, :class:`PlainProgress` lines elsewhere.

    ``status`` is free text shown after the bar (e.g. "12.3 scans/s, 4.1x real time").
    ``notice`` is a line said on stderr at the first call, whatever ``FEWSHOT_PROGRESS``
    says (not progress: how the command runs, e.g. the size it resizes the images to). At
    the first call, not before: the command's checks of its input come first, and an error
    among them stays the one line on stderr.
    """
    mode = os.environ.get("FEWSHOT_PROGRESS", "auto").strip().lower() or "auto"
    if mode not in PROGRESS_MODES:
        raise FewshotError("FEWSHOT_PROGRESS", f"expected one of {', '.join(PROGRESS_MODES)}")
    console = Console(stderr=True)
    if mode == "auto":
        mode = "bar" if console.is_terminal else "plain"

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    if mode == "none":
        yield _with_notice(lambda done, total, status="": None, notice, say)
        return
    if mode == "plain":
        plain = PlainProgress(description)
        stop = threading.Event()

        def clock() -> None:
            while not stop.wait(1.0):
                plain.tick()

        thread = threading.Thread(target=clock, name=f"{description}-progress", daemon=True)
        thread.start()
        try:
            yield _with_notice(plain, notice, say)
        finally:
            stop.set()
            thread.join()
        plain.finish()
        return
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
    )
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(description, total=None, status="")

        def advance(done: int, total: int, status: str = "") -> None:
            bar.update(task, completed=done, total=total, status=status)

        def above(text: str) -> None:  # printed above the live bar, which stays at the bottom
            bar.console.print(text, markup=False, highlight=False, soft_wrap=True)

        yield _with_notice(advance, notice, above)
