"""Keeping freed memory for reuse: the per-scan temporaries of a long loop.

glibc's malloc serves a block above its mmap threshold (128 KiB at first) with a fresh
``mmap`` and returns it to the kernel on ``free``; the next block of the same size is mapped
again, and the kernel zeroes each of its pages on first touch. `fewshot map` allocates a few
MiB of such temporaries per scan (a scan's points, its probabilities, the projections and
the depth buffer of each camera), so on a virtual machine where a page fault costs
microseconds a third of a projection went to page faults (1.6 ms of 60k points' four
output arrays, 0.01 ms with the memory kept). :func:`keep_freed_memory` raises the mmap
threshold to :data:`MMAP_THRESHOLD` and the trim threshold to :data:`TRIM_THRESHOLD`: blocks
below the first come from the heap and freed ones stay there for the next scan, at most the
second of them kept unused. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

#: Blocks up to this size come from the heap (larger ones: the voxel table, mapped).
MMAP_THRESHOLD = 32 << 20
#: Freed heap memory kept for reuse before it is returned to the kernel.
TRIM_THRESHOLD = 64 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_done = False


def keep_freed_memory() -> bool:
    """Set glibc's thresholds once for this process; whether they were set (glibc only)."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    _done = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
    return _done
