"""LabelMe JSON (one file per image, ``labelme`` >= 4).

Shapes: ``polygon``, ``rectangle``, ``oriented_rectangle`` (4 corners), ``circle`` (centre
and a point on the circle), ``line``, ``linestrip``, ``point``, ``points`` and ``mask`` (a
base64 PNG covering the box of its two points). They are drawn with the same PIL calls as
``labelme.utils.shape_to_mask`` (labelme 6.3), straight into one canvas, later shapes
winning as in ``labelme.utils.shapes_to_label``. Lines are ``stroke_width`` pixels wide
(flat ends as PIL draws them) and points are discs of radius ``stroke_width / 2``: where
labelme's own ``shape_to_mask`` takes ``line_width`` (10) and ``point_size`` (5, a radius),
so at the default ``stroke_width`` of 5 these scribbles are half labelme's width and
radius, on purpose (a scribble marks a class, and a thin one crosses fewer boundaries;
docs/labels.md). ``imagePath`` may be a Windows path.
"""

from __future__ import annotations

import base64
import binascii
import io
import os
from collections.abc import Iterator
from pathlib import Path, PureWindowsPath

import numpy as np
from PIL import Image, ImageDraw, UnidentifiedImageError

from fewshot_seg.core.errors import FewshotError
from label_tools import raster
from label_tools.coco import read_json
from label_tools.names import ClassMap
from label_tools.report import ReadReport


def json_files(export: str | os.PathLike[str]) -> list[Path]:
    """The export's JSON files: the file itself, or every ``*.json`` under the folder."""
    root = Path(export)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise FewshotError(root, "no such file or folder")
    files = sorted(p for p in root.rglob("*.json") if p.is_file())
    if not files:
        raise FewshotError(root, "no .json files")
    return files


def image_path_name(image_path: str) -> str:
    """``imagePath`` as a POSIX relative path, whichever OS wrote it."""
    return PureWindowsPath(image_path).as_posix() if "\\" in image_path else image_path


def _decode_mask(data: str, where: str) -> np.ndarray:
    try:
        with Image.open(io.BytesIO(base64.b64decode(data, validate=False))) as im:
            return np.asarray(im.convert("L")) > 0
    except (binascii.Error, UnidentifiedImageError, OSError, ValueError) as exc:
        raise ValueError(f"{where}: undecodable mask: {exc}") from None


def _draw(
    canvas: Image.Image,
    draw: ImageDraw.ImageDraw,
    shape: dict,
    value: int,
    stroke_width: float,
    where: str,
) -> Image.Image:
    kind = shape.get("shape_type") or "polygon"
    try:
        points = np.asarray(shape.get("points") or [], dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: malformed points") from None
    if not np.isfinite(points).all():
        raise ValueError(f"{where}: malformed points")
    xy = [tuple(p) for p in points.tolist()]

    def need(count: int) -> None:
        if len(xy) != count:
            raise ValueError(f"{where}: a {kind} needs {count} points, got {len(xy)}")

    if kind == "circle":
        need(2)
        (cx, cy), (px, py) = xy
        d = float(np.hypot(cx - px, cy - py))
        draw.ellipse([cx - d, cy - d, cx + d, cy + d], outline=value, fill=value)
    elif kind == "rectangle":
        need(2)
        (x0, y0), (x1, y1) = xy
        box = [min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)]
        draw.rectangle(box, outline=value, fill=value)
    elif kind in ("line", "linestrip"):
        if kind == "line":
            need(2)
        elif len(xy) < 2:
            raise ValueError(f"{where}: a linestrip needs at least 2 points")
        draw.line(xy=xy, fill=value, width=max(1, int(round(stroke_width))))
    elif kind in ("point", "points"):
        if kind == "point":
            need(1)
        r = stroke_width / 2.0
        for cx, cy in xy:
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], outline=value, fill=value)
    elif kind == "mask":
        need(2)
        patch = _decode_mask(str(shape.get("mask") or ""), where)
        (x1, y1), _ = points.astype(int)
        array = np.array(canvas)
        raster.paste_box(array, patch, left=int(x1), top=int(y1), value=value)
        return Image.fromarray(array, mode="L")
    elif kind == "oriented_rectangle":
        need(4)
        draw.polygon(xy=xy, outline=value, fill=value)
    elif kind == "polygon":
        if len(xy) <= 2:
            raise ValueError(f"{where}: a polygon needs more than 2 points, got {len(xy)}")
        draw.polygon(xy=xy, outline=value, fill=value)
    else:
        raise ValueError(f"{where}: unsupported shape_type {kind!r}")
    return canvas


SHAPE_TYPES = (
    "polygon", "rectangle", "oriented_rectangle", "circle", "line", "linestrip", "point",
    "points", "mask",
)  # fmt: skip


def render_labelme(
    document: dict,
    classes: ClassMap,
    *,
    stroke_width: float,
    path: str,
    report: ReadReport | None = None,
) -> tuple[str, np.ndarray]:
    """One parsed LabelMe document -> (image name, (H, W) uint8 class-index mask).

    A ``shape_type`` outside :data:`SHAPE_TYPES` is an unknown element of ``report``.
    ``group_id`` needs nothing: labelme's own ``shapes_to_label`` gives every shape its own
    label's class and uses groups only for instance ids.
    """
    report = ReadReport() if report is None else report
    try:
        height, width = int(document["imageHeight"]), int(document["imageWidth"])
        name = image_path_name(str(document["imagePath"]))
        shapes = document.get("shapes") or []
    except (KeyError, TypeError, ValueError):
        raise FewshotError(
            path, "not a LabelMe file (needs imagePath, imageHeight, imageWidth)"
        ) from None
    if height <= 0 or width <= 0 or not isinstance(shapes, list):
        raise FewshotError(path, "not a LabelMe file (bad image size or shapes)")
    canvas = Image.new("L", (width, height), 255)
    draw = ImageDraw.Draw(canvas)
    for number, shape in enumerate(shapes):
        if not isinstance(shape, dict) or "label" not in shape:
            raise FewshotError(path, f"shape {number} has no label")
        kind = shape.get("shape_type") or "polygon"
        if kind not in SHAPE_TYPES:
            report.unknown(path, f"shape {number}: unknown shape_type {kind!r}", str(kind))
            continue
        value = classes.index(str(shape["label"]), path)
        report.read[kind] += 1
        try:
            updated = _draw(canvas, draw, shape, value, stroke_width, f"shape {number}")
        except ValueError as exc:
            raise FewshotError(path, str(exc)) from None
        if updated is not canvas:
            canvas, draw = updated, ImageDraw.Draw(updated)
    return name, np.array(canvas, dtype=np.uint8)


def read_labelme(
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    stroke_width: float = 5.0,
    report: ReadReport | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read LabelMe JSON files (a folder of them, or one).

    ``report`` counts the shapes by ``shape_type`` (see :func:`render_labelme`).

    Yields:
        (``imagePath`` as a POSIX path, (H, W) uint8 class-index mask), per file in name order.

    Raises:
        FewshotError: malformed JSON, missing fields, bad shapes, unknown label names.
    """
    report = ReadReport() if report is None else report
    for path in json_files(export):
        document = read_json(path)
        if not isinstance(document, dict):
            raise FewshotError(path, "not a LabelMe file (top level is not an object)")
        yield render_labelme(
            document, classes, stroke_width=stroke_width, path=str(path), report=report
        )
