"""``fewshot ARGS`` in a process of its own that starts in milliseconds, for kill and resume tests.

``python -m fewshot_seg train ...`` imports torch, timm and torchvision (with torch._dynamo,
which torchvision imports) before it does anything: about 10 s of CPU on the 2-core machine,
most of what a test that kills a short training and resumes it spends. Here the process is a
child of the fork server that :func:`fewshot_seg.core.parallel.worker_context` starts once
per test process with torch and timm imported: it is forked, not exec'd, and then runs the
CLI's own ``main`` with the arguments, environment (``OMP_NUM_THREADS`` applied to torch, as
a fresh interpreter reads it), working directory and umask it is given.

It is still a real process of its own: it is signalled and SIGKILLed, its stop handlers are
the CLI's, its exit code is the CLI's (``-signal`` when a signal killed it, as
:class:`subprocess.Popen` reports it), and its stdout and stderr are files read back. What it
does not check is the interpreter's start (``python -m fewshot_seg``, the console script):
tests/test_cli.py and tests/test_promises.py run those as real subprocesses.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fewshot_seg.core.parallel import (
    ParentState,
    parent_state,
    take_parent_state,
    worker_context,
)
from tests.support.terminal import sighup_as_from_a_terminal


def _child(args: list[str], parent: ParentState, cwd: str, out: str,
           err: str) -> None:  # fmt: skip
    """The forked process: the given environment, umask and output files, then the CLI's main."""
    for path, fd in ((out, 1), (err, 2)):
        handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(handle, fd)
        os.close(handle)
    take_parent_state(parent)
    sighup_as_from_a_terminal()  # a command typed at a terminal, even under `nohup make test`
    os.chdir(cwd)
    sys.argv = ["fewshot", *args]
    from fewshot_seg.cli.main import main

    main(args)


class FewshotProcess:
    """A started ``fewshot`` process: the parts of :class:`subprocess.Popen` the tests use."""

    def __init__(self, args: Sequence[Any], env: Mapping[str, str], cwd: Path | str) -> None:
        import timm  # noqa: F401  (the fork server imports what this process has: timm too)

        self.args = [str(a) for a in args]
        self._folder = tempfile.TemporaryDirectory(prefix="fewshot-process-")
        self._out = Path(self._folder.name) / "stdout"
        self._err = Path(self._folder.name) / "stderr"
        context = worker_context()
        self._process = context.Process(  # type: ignore[attr-defined]
            target=_child,
            args=(self.args, parent_state(env), str(cwd), str(self._out), str(self._err)),
        )
        self._process.start()
        self.pid: int = self._process.pid

    @property
    def returncode(self) -> int | None:
        """The exit code (``-N``: killed by signal N), None while it runs."""
        return self._process.exitcode

    def poll(self) -> int | None:
        """The exit code once it has ended, else None."""
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the end; :class:`subprocess.TimeoutExpired` after ``timeout`` seconds."""
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0)
        return self._process.exitcode

    def send_signal(self, signum: int) -> None:
        """Send ``signum`` to the process (nothing when it has ended)."""
        if self._process.exitcode is None:
            os.kill(self.pid, signum)

    def output(self) -> tuple[str, str]:
        """Its stdout and stderr so far."""
        read = lambda path: path.read_text(errors="replace") if path.exists() else ""  # noqa: E731
        return read(self._out), read(self._err)

    def close(self) -> None:
        """Kill it if it still runs; remove its output files."""
        if self._process.exitcode is None:
            self._process.kill()
            self._process.join()
        self._folder.cleanup()


def start_fewshot(args: Sequence[Any], *, env: Mapping[str, str],
                  cwd: Path | str) -> FewshotProcess:  # fmt: skip
    """Start ``fewshot ARGS`` with ``env`` in ``cwd``; :meth:`FewshotProcess.close` it after."""
    return FewshotProcess(args, env, cwd)


def run_fewshot(args: Sequence[Any], *, env: Mapping[str, str], cwd: Path | str,
                timeout: float) -> subprocess.CompletedProcess[str]:  # fmt: skip
    """Run ``fewshot ARGS`` to its end, as :func:`subprocess.run` with ``capture_output``."""
    process = start_fewshot(args, env=env, cwd=cwd)
    try:
        code = process.wait(timeout)
        stdout, stderr = process.output()
        return subprocess.CompletedProcess(process.args, code, stdout, stderr)
    finally:
        process.close()
