"""Exclusive locks between processes, held on a file: the one file lock of the project.

A lock is a ``flock`` on an open file (``train.lock`` of a run folder, a grid cell's lock):
the kernel drops it when its process dies, even by SIGKILL, so a killed process never leaves
a stale lock, and a lock on a shared file system (NFS, Lustre with ``flock``) holds across
the hosts of a cluster. The holder writes its pid and host into the file, for the error
another process gives. POSIX only (``fcntl``), like the SLURM clusters it serves.
"""

from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path
from typing import TextIO


def try_lock(path: str | os.PathLike[str]) -> TextIO | None:
    """Take the lock of ``path`` (created if missing) without waiting.

    Returns:
        The open file that holds the lock (close it to let the lock go), with this
        process's ``pid N on HOST`` written into it; None when another process holds it.
    """
    handle = open(path, "a+", encoding="utf-8")  # noqa: SIM115 - held by the caller
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
    handle.flush()
    return handle


def lock_holder(path: str | os.PathLike[str]) -> str:
    """What the holder of ``path``'s lock wrote (``pid N on HOST``), ``unknown`` if nothing."""
    try:
        return Path(path).read_text(encoding="utf-8").strip() or "unknown"
    except OSError:
        return "unknown"


def is_locked(path: str | os.PathLike[str]) -> bool:
    """Whether a live process holds the lock of ``path`` now (False for a missing file)."""
    if not Path(path).is_file():
        return False
    with open(path, "a+", encoding="utf-8") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        return False
