"""``.npy`` arrays read safely from several threads at once.

numpy parses an ``.npy`` header with ``ast.literal_eval``. On CPython 3.11 (seen on 3.11.7,
the Python this project is tested on), ``ast.parse`` in two threads at once can fail with
``SystemError: AST constructor recursion depth mismatch`` (CPython gh-106905): the depth
counter belongs to the interpreter, not the thread, and a garbage collection inside one
parse can run a finalizer that hands the GIL to another thread's parse.
The evaluation's prefetch threads and the mapper's reader thread load ``.npy`` files beside
the main thread, and the test-size demo failed on it (``tests/test_formats_npy.py``
reproduces it). Every ``.npy`` read of the package goes through :func:`read_npy`, which holds
one lock around numpy's reader; a memory-mapped read under it is a header and an ``mmap``.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from fewshot_seg.core.errors import FewshotError

# Re-entrant: a finalizer that reads an array while this thread holds the lock must not
# deadlock on it.
_READ_LOCK = threading.RLock()


def read_npy(path: str | os.PathLike[str], *, mmap: bool = False) -> np.ndarray:
    """An ``.npy`` array, without pickles; any failure is a :class:`FewshotError`.

    Args:
        path: the ``.npy`` file.
        mmap: memory-map it read-only (``np.load(mmap_mode="r")``) instead of reading it.

    Returns:
        The array as stored (dtype and shape of the file); read-only when ``mmap``.
    """
    try:
        with _READ_LOCK:
            array: np.ndarray = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
            return array
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        raise FewshotError(path, f"not a readable .npy file: {exc}") from None
