"""How worker processes start (fewshot_seg.core.parallel.worker_context).

Once torch is imported, pools fork their workers from a fork server that imported torch
before forking (a worker then imports nothing again). A fork server's worker would carry the
environment and umask of the moment the server started; it must carry the command's own, as a
spawned worker does. This module imports no torch itself, so that what a worker holds comes
from the server.
"""

from __future__ import annotations

import os
import signal
import sys

import pytest

from fewshot_seg.core.parallel import parallel_map, worker_context


def _probe(_: int) -> tuple[str | None, int, bool, int, bool]:
    """In a worker: the probe variable, umask, preloaded torch, threads, SIGHUP blocked.

    The fork server blocks SIGHUP; a worker must not.
    """
    mask = os.umask(0)
    os.umask(mask)
    preloaded = "torch" in sys.modules
    threads = sys.modules["torch"].get_num_threads() if preloaded else 0
    hup_blocked = signal.SIGHUP in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    return os.environ.get("FEWSHOT_PROBE"), mask, preloaded, threads, hup_blocked


@pytest.mark.skipif(sys.platform != "linux", reason="fork servers are Linux's here")
def test_a_fork_servers_worker_has_the_commands_environment_and_umask(monkeypatch):
    import torch  # noqa: F401  (a parent with torch: its workers come from the fork server)

    assert worker_context().get_start_method() == "forkserver"
    # The server runs from here on, with this environment and umask.
    first = list(parallel_map(_probe, [0, 1], workers=2))
    threads = 3 if first[0][3] != 3 else 2  # not the count the server's environment gave
    monkeypatch.setenv("FEWSHOT_PROBE", "set after the server started")
    monkeypatch.setenv("OMP_NUM_THREADS", str(threads))
    before = os.umask(0o027)
    try:
        seen = list(parallel_map(_probe, [0, 1], workers=2))
    finally:
        os.umask(before)
    assert seen == [("set after the server started", 0o027, True, threads, False)] * 2


def test_before_torch_a_pool_forks_the_command_itself():
    # A fresh interpreter: this test process has torch imported by other tests' modules.
    import subprocess

    script = (
        "from fewshot_seg.core.parallel import worker_context; "
        "print(worker_context().get_start_method())"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            check=True)  # fmt: skip
    assert result.stdout.strip() == ("fork" if sys.platform == "linux" else "spawn")
