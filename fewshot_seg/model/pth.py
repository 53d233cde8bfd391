"""Reading ``.pth`` checkpoints without running pickled code.

A ``.pth`` is a pickle, and unpickling can call any function the file names. Every file is
read by torch's own restricted unpickler (``torch.load(weights_only=True)``: tensors and
plain containers); never by a full unpickle. Training frameworks also pickle their own
objects beside the weights (mmengine's Runner stores ``message_hub`` with
``mmengine.logging.history_buffer.HistoryBuffer`` and numpy values): the globals such a file
names are listed first, statically (``torch.serialization.get_unsafe_globals_in_checkpoint``,
nothing unpickled), and

- those of the frameworks whose checkpoints this project reads (:data:`INERT_NAMESPACES`)
  are bound to inert :class:`Placeholder` classes for the restricted unpickler, which only
  record their arguments: no code of theirs (or anyone's) runs and none need be installed;
- any other global (``posix.system``, ``builtins.eval``, ...) refuses the file, naming it.

A file torch cannot read at all is named for what it is (text, a zip that is not a torch
archive, HDF5, safetensors, ...) by :func:`describe_file`.
"""

from __future__ import annotations

import os
import re
import struct
import zipfile
from pathlib import Path
from typing import Any

import torch

from fewshot_seg.core.errors import FewshotError

INERT_NAMESPACES = ("mmengine.", "mmseg.", "mmcv.", "mmdet.", "numpy.")
"""Modules whose pickled objects (training logs, numpy scalars) become placeholders."""

INERT_GLOBALS = frozenset({"builtins.getattr", "_codecs.encode"})
"""The two builtins numpy's own pickles name (placeholders as well: never called)."""


class Placeholder:
    """Stands in for a pickled object of a class this project does not import.

    Constructing one (the unpickler's REDUCE / NEWOBJ / BUILD) only records the arguments;
    ``pickled_name`` is the ``module.qualname`` the file named.
    """

    pickled_name = "?"
    args: tuple[Any, ...]
    state: Any  # whatever the pickle's BUILD passed

    def __new__(cls, *args: Any, **kwargs: Any) -> Placeholder:
        """Record the pickle's constructor arguments instead of building the object."""
        instance = super().__new__(cls)
        instance.args = args
        instance.state = None
        return instance

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"<placeholder for {self.pickled_name}>"


_TORCH_ARCHIVE = "a torch archive torch cannot read (damaged, or from a newer torch?)"
_PICKLE = "a pickle torch cannot read as a checkpoint"
_UNKNOWN = "not a torch checkpoint (unknown binary format)"


def _placeholder(name: str) -> type[Placeholder]:
    return type(name.rsplit(".", 1)[-1], (Placeholder,), {"pickled_name": name})


def describe_file(path: Path) -> str:
    """What a file is, from its first bytes, for the error of a file torch cannot load.

    Returns:
        a short phrase such as ``a text file (starts 'version https://git-lfs...')``.
    """
    try:
        with path.open("rb") as handle:
            head = handle.read(512)
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    if not head:
        return "an empty file"
    if head.startswith(b"PK"):
        return _describe_zip(path)
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "an HDF5 file (Keras / TensorFlow weights?), not a torch checkpoint"
    if head.startswith(b"\x93NUMPY"):
        return "a NumPy .npy array, not a checkpoint"
    if head.startswith(b"\x1f\x8b"):
        return "a gzip file: decompress it first"
    if head[257:262] == b"ustar":
        return "a tar archive: extract it first"
    if len(head) >= 9:
        (header_length,) = struct.unpack("<Q", head[:8])
        if head[8:9] == b"{" and 0 < header_length < 100_000_000:
            return "a safetensors file: name it .safetensors"
    if b"\x00" not in head:
        try:
            text = head.decode("utf-8")
        except UnicodeDecodeError:
            text = None
        if text is not None:
            first = text.strip().splitlines()[0][:40] if text.strip() else ""
            if first.startswith("version https://git-lfs"):
                return "a Git LFS pointer, not the weights: run 'git lfs pull'"
            if first.lower().startswith(("<!doctype html", "<html")):
                return "an HTML page (a failed download?), not a checkpoint"
            return f"a text file (starts {first!r}), not a checkpoint"
    if head[:1] == b"\x80":
        return _PICKLE
    return _UNKNOWN


def _describe_zip(path: Path) -> str:
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except zipfile.BadZipFile:
        return "a damaged zip archive (a truncated download?)"
    if any(n.endswith("/constants.pkl") or "/code/" in n for n in names):
        return "a TorchScript archive: load it with torch.jit.load and save its state_dict()"
    if any(n.endswith("data.pkl") for n in names):
        return _TORCH_ARCHIVE
    if names and all(n.endswith(".npy") for n in names):
        return "a NumPy .npz archive (timm's JAX weights? name it .npz)"
    shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
    return f"a zip archive that is not a torch checkpoint (holds {shown or 'nothing'})"


def _is_torch_zip(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as archive:
            return any(n.endswith("data.pkl") for n in archive.namelist())
    except (zipfile.BadZipFile, OSError):
        return False


def read_pth(path: str | os.PathLike[str], supported: str) -> dict[str, Any]:
    """Read a ``.pth`` checkpoint with the restricted unpickler.

    The objects of known frameworks become placeholders.

    Args:
        path: the file.
        supported: the layouts the caller reads, for the error message.

    Returns:
        the top-level dict (tensors on the CPU; framework objects as :class:`Placeholder`).

    Raises:
        FewshotError: a global outside :data:`INERT_NAMESPACES` (the file is refused before
            anything is unpickled), or a file that is not a torch checkpoint (named for what
            it is).
    """
    path = Path(path)
    stand_ins: dict[str, type[Placeholder]] = {}
    if _is_torch_zip(path):
        try:
            names = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
        except Exception as exc:  # a damaged pickle: torch's own message says where
            raise FewshotError(path, f"damaged torch archive: {_torch_reason(exc)}") from None
        _refuse_code(path, names, supported)
        stand_ins = {n: _placeholder(n) for n in names}
    # A legacy (non-zip) pickle cannot be listed statically: torch's unpickler stops at the
    # first unknown GLOBAL, before calling anything; bind it and read again.
    for _ in range(64):
        try:
            with torch.serialization.safe_globals([(c, n) for n, c in stand_ins.items()]):
                data = torch.load(path, map_location="cpu", weights_only=True)
            break
        except Exception as exc:  # pickle / zip errors of all kinds: the file is the problem
            found = re.search(r"GLOBAL ([\w.]+)", str(exc))
            if found is None or found.group(1) in stand_ins:
                raise FewshotError(path, _unloadable(path, exc, supported)) from None
            _refuse_code(path, [found.group(1)], supported)
            stand_ins[found.group(1)] = _placeholder(found.group(1))
    else:
        raise FewshotError(path, "too many pickled framework objects to read")
    if not isinstance(data, dict):
        raise FewshotError(
            path, f"holds a {type(data).__name__}, not a dict of tensors (supported: {supported})"
        )
    return data


def _refuse_code(path: Path, names: list[str], supported: str) -> None:
    refused = [n for n in names if not _inert(n)]
    if any(n.startswith("torch.nn.modules.") for n in refused):
        raise FewshotError(
            path,
            f"refused: a whole pickled model ({refused[0]}, torch.save(model)): load it where "
            "its code is and save model.state_dict() instead (nothing was run; supported: "
            f"{supported})",
        )
    if refused:
        raise FewshotError(
            path,
            f"refused: its pickle calls {', '.join(refused[:3])}: code, not checkpoint data "
            f"(nothing was run; supported: {supported})",
        )


def _unloadable(path: Path, exc: BaseException, supported: str) -> str:
    """What the file is, and torch's words where the file looks like a torch checkpoint."""
    description = describe_file(path)
    if description == _PICKLE:
        code = [n for n in _pickle_globals(path) if not n.startswith(_TORCH_OWN) and not _inert(n)]
        if code:
            return (
                f"refused: its pickle calls {', '.join(code[:3])}: code, not checkpoint data "
                f"(nothing was run; supported: {supported})"
            )
    if description in (_TORCH_ARCHIVE, _PICKLE, _UNKNOWN):
        description = f"{description} ({_torch_reason(exc)})"
    return f"{description}; supported: {supported}"


_TORCH_OWN = ("torch.", "collections.")


def _pickle_globals(path: Path, limit: int = 1 << 20) -> list[str]:
    """The globals the first pickle of a file names, read statically.

    With ``pickletools``: no object is built. ``STACK_GLOBAL`` takes its names from the strings
    pushed before it.
    """
    import pickletools

    try:
        data = path.read_bytes()[:limit]
    except OSError:
        return []
    names: list[str] = []
    strings: list[str] = []
    memo: dict[int, str] = {}
    try:
        for op, arg, _ in pickletools.genops(data):
            if op.name == "GLOBAL":
                names.append(str(arg).replace(" ", "."))
            elif isinstance(arg, str) and "UNICODE" in op.name:
                strings.append(arg)
            elif op.name == "MEMOIZE" and strings:
                memo[len(memo)] = strings[-1]
            elif op.name in ("BINGET", "LONG_BINGET", "GET") and arg in memo:
                strings.append(memo[arg])
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                names.append(f"{strings[-2]}.{strings[-1]}")
    except (ValueError, EOFError):  # a damaged or cut pickle: what was read so far
        pass
    return list(dict.fromkeys(names))


def _torch_reason(exc: BaseException) -> str:
    """Torch's reason, without the advice to load with weights_only=False."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for index, line in enumerate(lines):
        if line.startswith("WeightsUnpickler error:"):
            rest = line.removeprefix("WeightsUnpickler error:").strip()
            return rest or (lines[index + 1] if index + 1 < len(lines) else line)
    return lines[0] if lines else type(exc).__name__


def _inert(name: str) -> bool:
    return name in INERT_GLOBALS or name.startswith(INERT_NAMESPACES)
