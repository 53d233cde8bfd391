"""The binary files of a log and of release sequences, checked against their formats.

Checked from the file's size (and, for images, header and end) before anything is read or
written, so that a truncated or mis-sized file is an error naming it with its real size,
never a silently dropped point:

- a scan (``.bin``, KITTI layout): float32 x, y, z, intensity, 16 bytes a point;
- point labels (``.label``, SemanticKITTI encoding): one uint32 a point of its scan;
- an image (``.png`` / ``.jpg``): a PNG or JPEG by its signature, ending as its format
  ends (PNG's ``IEND`` chunk, JPEG's end-of-image marker), of its camera's size.

See docs/formats.md ("The robot log").
"""

from __future__ import annotations

import os
from pathlib import Path

from fewshot_seg.core.errors import FewshotError

__all__ = [
    "LABEL_BYTES",
    "SCAN_POINT_BYTES",
    "check_image_file",
    "label_count",
    "scan_points",
]

#: Bytes of one scan point: float32 x, y, z (m) and intensity.
SCAN_POINT_BYTES = 16
#: Bytes of one point label: a little-endian uint32 (class id low 16 bits, instance high).
LABEL_BYTES = 4

_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the IEND chunk: length 0, type, CRC
_JPEG_EOI = b"\xff\xd9"
_JPEG_TAIL = 256  # bytes at the end searched for the end-of-image marker (padding allowed)


def _size(path: str | os.PathLike[str]) -> int:
    try:
        return os.path.getsize(path)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except OSError as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None


def scan_points(path: str | os.PathLike[str]) -> int:
    """The point count of a ``.bin`` scan, from its size.

    Raises:
        FewshotError: no such file, or a size that is not a whole number of 16-byte points
            (a truncated scan; the message gives its size in bytes).
    """
    size = _size(path)
    if size % SCAN_POINT_BYTES:
        raise FewshotError(
            path,
            f"truncated scan: {size} bytes is not a multiple of {SCAN_POINT_BYTES} "
            f"(float32 x, y, z, intensity a point): {size // SCAN_POINT_BYTES} points and "
            f"{size % SCAN_POINT_BYTES} bytes over",
        )
    return size // SCAN_POINT_BYTES


def label_count(
    path: str | os.PathLike[str], points: int | None = None, scan: str = "its scan"
) -> int:
    """The label count of a ``.label`` file, from its size; checked against ``points``.

    Args:
        path: the ``.label`` file.
        points: the point count of its scan; None: not checked.
        scan: how the message names the scan.

    Raises:
        FewshotError: no such file, a size that is not whole uint32s, or (with ``points``) a
            count other than one label a point (the message gives its size in bytes).
    """
    size = _size(path)
    if size % LABEL_BYTES:
        raise FewshotError(
            path,
            f"not a .label file: {size} bytes is not a multiple of {LABEL_BYTES} "
            "(one uint32 a point)",
        )
    count = size // LABEL_BYTES
    if points is not None and count != points:
        raise FewshotError(
            path,
            f"{count} labels, but {scan} has {points} points (the file is {size} bytes, "
            "one uint32 a point)",
        )
    return count


def check_image_file(
    path: str | os.PathLike[str], size: tuple[int, int] | None = None
) -> tuple[int, int]:
    """Check an image file: a PNG or JPEG by its signature, complete, of ``size``.

    Args:
        path: the image.
        size: (width, height) it must have (its camera's); None: any.

    Returns:
        The image's (width, height) from its header.

    Raises:
        FewshotError: no such file, not a PNG or JPEG, a file cut short (no ``IEND`` chunk /
            end-of-image marker at its end), another size than ``size``.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    nbytes = _size(path)
    try:
        with Image.open(path) as im:
            kind, found = im.format, im.size
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise FewshotError(path, f"not a readable image ({nbytes} bytes): {exc}") from None
    with path.open("rb") as stream:
        stream.seek(max(0, nbytes - _JPEG_TAIL))
        tail = stream.read()
    if kind == "PNG":
        complete = tail.endswith(_PNG_END)
        end = "the IEND chunk"
    elif kind == "JPEG":
        complete = _JPEG_EOI in tail
        end = "the end-of-image marker FFD9"
    else:
        raise FewshotError(path, f"a {kind} image: expected a PNG or JPEG")
    if not complete:
        raise FewshotError(path, f"truncated {kind}: {nbytes} bytes, without {end} at its end")
    if size is not None and tuple(found) != tuple(size):
        raise FewshotError(
            path,
            f"image is {found[0]}x{found[1]}, but its camera's images are {size[0]}x{size[1]}",
        )
    return found[0], found[1]
