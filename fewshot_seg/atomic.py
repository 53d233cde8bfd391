"""Atomic writes: everything is written to a temporary sibling, then renamed into place.

A command that fails half-way therefore leaves either the old file / folder or nothing, never
a truncated one (DESIGN section 10). The temporary sibling lives in the destination's own
folder so that the final ``os.replace`` is a rename on one file system.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from fewshot_seg.errors import FewshotError


def _temp_sibling(dst: Path, directory: bool) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{dst.name}.tmp-"
    if directory:
        return Path(tempfile.mkdtemp(prefix=prefix, dir=dst.parent))
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=dst.suffix, dir=dst.parent)
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(dst: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``dst``; on success rename it onto ``dst``.

    For libraries that write to a path themselves (``safetensors.torch.save_file``,
    ``DataFrame.to_parquet``, ``PIL.Image.save``). The temporary file keeps ``dst``'s suffix so
    that writers choosing a format by extension pick the right one. On an exception the
    temporary file is removed and ``dst`` is untouched.
    """
    dst = Path(dst)
    tmp = _temp_sibling(dst, directory=False)
    try:
        yield tmp
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(dst: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``dst`` atomically."""
    with atomic_path(dst) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(dst: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` to ``dst`` atomically."""
    atomic_write_bytes(dst, text.encode("utf-8"))


def check_destination(dst: str | os.PathLike[str], overwrite: bool = False) -> None:
    """Refuse an output folder :func:`atomic_directory` would refuse, before any work.

    Raises:
        FewshotError: ``dst`` exists (and ``overwrite`` is false) or is a file.
    """
    dst = Path(dst)
    if dst.exists() and (not overwrite or not dst.is_dir()):
        what = "is a file" if not dst.is_dir() else "already exists (use --overwrite)"
        raise FewshotError(dst, what)


@contextlib.contextmanager
def atomic_directory(dst: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``dst``; on success rename it to ``dst``.

    Args:
        dst: the folder to create.
        overwrite: replace an existing ``dst``. The old folder is moved aside first and
            deleted only after the new one is in place.

    Raises:
        FewshotError: ``dst`` exists (and ``overwrite`` is false) or is a file.
    """
    dst = Path(dst)
    check_destination(dst, overwrite)
    tmp = _temp_sibling(dst, directory=True)
    try:
        yield tmp
        if dst.exists():
            old = _temp_sibling(dst, directory=True)
            old.rmdir()
            os.replace(dst, old)
            os.replace(tmp, dst)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
