"""The one file lock (fewshot_seg.core.locks): exclusive, named, gone with its process."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from fewshot_seg.core.locks import is_locked, lock_holder, try_lock


def test_a_held_lock_refuses_a_second_holder_and_names_the_first(tmp_path):
    path = tmp_path / "train.lock"
    assert not is_locked(path) and lock_holder(path) == "unknown"
    held = try_lock(path)
    assert held is not None
    # flock belongs to an open file: a second open of the same file is another holder.
    assert try_lock(path) is None and is_locked(path)
    assert lock_holder(path) == f"pid {os.getpid()} on {socket.gethostname()}"
    held.close()
    assert not is_locked(path)
    again = try_lock(path)
    assert again is not None
    again.close()


def test_the_lock_of_a_killed_process_is_gone(tmp_path):
    path = tmp_path / "cell.lock"
    script = (
        "import sys, time; from fewshot_seg.core.locks import try_lock; "
        f"h = try_lock({str(path)!r}); print('held', flush=True); time.sleep(60)"
    )
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "held"
        assert is_locked(path) and lock_holder(path).startswith(f"pid {process.pid} on ")
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
        deadline = time.monotonic() + 10  # the kernel releases it as the process ends
        while is_locked(path) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not is_locked(path)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
