"""Atomic writes: everything is written to a temporary sibling, then renamed into place.

A command that fails half-way therefore leaves either the old file / folder or nothing, never
a truncated one. The temporary sibling lives in the destination's own folder so that the
final ``os.replace`` is a rename on one file system.

A temporary is named ``.<name>.tmp-<pid>@<host>-<random>``: the process that owns it and the
machine it runs on. A run killed by SIGKILL (or a power cut) cannot remove its temporaries,
so the next write to the same destination removes those of processes of this host that are
gone (a temporary of another host, on a shared file system, is never touched: its owner may
be alive there).

Temporaries are made by ``mkdtemp`` / ``mkstemp``, which create them 0700 / 0600 whatever the
umask; they are given the permissions a plain ``mkdir`` / ``open`` would give (the umask
applied to 0777 / 0666) before the rename, so a team sharing a folder can read the results.
A file a library wrote to the temporary path of :func:`atomic_path` gets them again just before
its rename (some writers, such as safetensors, replace the file with one of their own).

Before any work, a command checks its output against its inputs with
:func:`refuse_output_inside_inputs`: with ``--overwrite`` an output that is (or contains) an
input would delete it.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.parallel import stop_signals_held

_HOST = re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname()) or "host"


def current_umask() -> int:
    """The process's umask (e.g. ``0o022``), read without changing it where Linux allows."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0)  # elsewhere: the only portable way, set back at once
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def remove_stale_temporaries(dst: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries of ``dst`` left by processes of this host that are gone.

    Returns:
        The paths removed (temporaries of live processes and of other hosts are kept).
    """
    dst = Path(dst)
    pattern = re.compile(rf"^\.{re.escape(dst.name)}\.tmp-(\d+)@{re.escape(_HOST)}-")
    removed = []
    with contextlib.suppress(FileNotFoundError, NotADirectoryError):
        for entry in os.scandir(dst.parent):
            match = pattern.match(entry.name)
            if not match or int(match.group(1)) == os.getpid():
                continue
            if _pid_alive(int(match.group(1))):
                continue
            path = Path(entry.path)
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _temp_sibling(dst: Path, *, directory: bool) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(dst)
    prefix = f".{dst.name}.tmp-{os.getpid()}@{_HOST}-"
    umask = current_umask()
    if directory:
        path = Path(tempfile.mkdtemp(prefix=prefix, dir=dst.parent))
        path.chmod(0o777 & ~umask)
        return path
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=dst.suffix, dir=dst.parent)
    try:
        os.fchmod(fd, 0o666 & ~umask)
    finally:
        os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(dst: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``dst``; on success rename it onto ``dst``.

    For libraries that write to a path themselves (``safetensors.torch.save_file``,
    ``DataFrame.to_parquet``, ``PIL.Image.save``). The temporary file keeps ``dst``'s suffix so
    that writers choosing a format by extension pick the right one. On an exception (a
    signal included) the temporary file is removed and ``dst`` is untouched.
    """
    dst = Path(dst)
    tmp = _temp_sibling(dst, directory=False)
    try:
        yield tmp
        # A writer may have replaced the file rather than written into it (safetensors 0.8
        # leaves ``tmp`` 0600 whatever its mode was): the mode of a plain ``open`` again.
        os.chmod(tmp, 0o666 & ~current_umask())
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


def check_destination(dst: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    """Refuse an output folder :func:`atomic_directory` would refuse, before any work.

    Raises:
        FewshotError: ``dst`` exists (and ``overwrite`` is false) or is a file.
    """
    dst = Path(dst)
    if dst.exists() and (not overwrite or not dst.is_dir()):
        what = "is a file" if not dst.is_dir() else "already exists (use --overwrite)"
        raise FewshotError(dst, what)


def refuse_output_inside_inputs(
    out: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str] | None]
) -> None:
    """Refuse an output that is, contains, or lies inside one of the command's inputs.

    Both sides are resolved through symlinks (and ``..``), so a link to a dataset is the
    dataset. Call it before any work: with ``--overwrite`` such an output would delete the
    input, and without it the command would write into (modify) an input.

    Args:
        out: the file or folder the command writes.
        inputs: every file or folder the command reads (datasets, logs, checkpoints, runs,
            configs); ``None`` entries (an option not given) are skipped.

    Raises:
        FewshotError: naming ``out`` and the input it collides with.
    """
    target = Path(out).resolve()
    for item in inputs:
        if item is None:
            continue
        source = Path(item).resolve()
        if target == source:
            what = "is"
        elif target.is_relative_to(source):
            what = "lies inside"
        elif source.is_relative_to(target):
            what = "contains"
        else:
            continue
        raise FewshotError(out, f"the output {what} the input {item}: choose another output")


@contextlib.contextmanager
def atomic_directory(dst: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``dst``; on success rename it to ``dst``.

    Args:
        dst: the folder to create.
        overwrite: replace an existing ``dst``. The old folder is moved aside first and
            deleted only after the new one is in place.

    Raises:
        FewshotError: ``dst`` exists (and ``overwrite`` is false) or is a file.
    """
    dst = Path(dst)
    check_destination(dst, overwrite=overwrite)
    tmp = _temp_sibling(dst, directory=True)
    try:
        yield tmp
        if dst.exists():
            old = _temp_sibling(dst, directory=True)
            old.rmdir()
            # A stop signal between the two renames would leave no output at all (and the
            # old one under a temporary's name): it waits until both are done.
            swapped = False
            try:
                with stop_signals_held():
                    os.replace(dst, old)
                    try:
                        os.replace(tmp, dst)
                    except BaseException:
                        os.replace(old, dst)  # the old output back in place
                        raise
                    swapped = True
            finally:
                if swapped:  # also when the held signal is raised on the way out
                    shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
