"""CVAT for images 1.1 / CVAT for video 1.1 XML exports.

Shapes read: ``<polygon>``, ``<polyline>`` and ``<points>`` (scribbles, stroked), ``<box>``
(with ``rotation``, degrees clockwise about its centre), ``<ellipse>`` and ``<mask>`` (CVAT's
RLE: row-major runs over the ``left/top/width/height`` box, alternating 0/1, the first run
counting zeros). ``<tag>`` carries no pixels and is ignored, as are ``<skeleton>`` and
``<cuboid>`` (keypoint and 3D annotations, not regions). In video exports each ``<track>``
contributes its shape of every frame, except those with ``outside="1"`` (the object has left
the view); frame ``f`` is named ``frame_{f:06d}`` as in CVAT's own frame export.

Within an image, shapes are painted by ascending ``z_order``, then document order (later
wins), as CVAT draws them.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from fewshot_seg.errors import FewshotError
from label_tools import raster
from label_tools.archive import open_export
from label_tools.names import ClassMap

SHAPES = ("polygon", "polyline", "points", "box", "ellipse", "mask")
IGNORED = ("tag", "skeleton", "cuboid", "attribute")


@dataclass(frozen=True)
class _Shape:
    kind: str
    attrs: dict[str, str]
    z_order: int
    position: int


def _float(attrs: dict[str, str], key: str, where: str) -> float:
    try:
        value = float(attrs[key])
    except KeyError:
        raise ValueError(f"{where}: missing attribute {key!r}") from None
    except ValueError:
        raise ValueError(f"{where}: attribute {key}={attrs[key]!r} is not a number") from None
    if not np.isfinite(value):
        raise ValueError(f"{where}: attribute {key}={attrs[key]!r} is not finite")
    return value


def _int(attrs: dict[str, str], key: str, where: str) -> int:
    value = _float(attrs, key, where)
    if value != int(value):
        raise ValueError(f"{where}: attribute {key}={attrs[key]!r} is not an integer")
    return int(value)


def _points(attrs: dict[str, str], where: str) -> np.ndarray:
    """``"x0,y0;x1,y1;..."`` -> (N, 2) float64."""
    text = attrs.get("points")
    if text is None:
        raise ValueError(f"{where}: missing attribute 'points'")
    try:
        pts = np.array(
            [[float(v) for v in p.split(",")] for p in text.strip().split(";") if p.strip()],
            dtype=np.float64,
        )
    except ValueError:
        raise ValueError(f"{where}: malformed points {text[:60]!r}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
        raise ValueError(f"{where}: malformed points {text[:60]!r}")
    return pts


def decode_cvat_rle(rle: str, width: int, height: int) -> np.ndarray:
    """CVAT's mask RLE (``"r0, r1, ..."``, row-major, zeros first) -> (height, width) bool."""
    try:
        counts = np.array([int(v) for v in rle.replace(" ", "").split(",") if v], np.int64)
    except ValueError:
        raise ValueError(f"malformed rle {rle[:60]!r}") from None
    return raster.runs_to_mask(counts, height, width, order="C")


def shape_mask(
    kind: str, attrs: dict[str, str], height: int, width: int, stroke_width: float, where: str
) -> tuple[Any, Any]:
    """Rasterise one CVAT shape.

    Returns:
        (mask, offset): a (height, width) bool mask and None; for ``<mask>`` the mask of its
        own box and that box's (left, top) in pixels; for polygons, boxes and ellipses a
        pycocotools RLE object (painted with :func:`label_tools.raster.paint_rle`) and
        ``"rle"``.

    Raises:
        ValueError: a missing or malformed attribute (the message names ``where``).
    """
    if kind == "polygon":
        return raster.polygon_rle([_points(attrs, where)], height, width), "rle"
    if kind == "polyline":
        return raster.stroke_mask(_points(attrs, where), stroke_width, height, width), None
    if kind == "points":
        return raster.points_mask(_points(attrs, where), stroke_width, height, width), None
    if kind == "box":
        corners = raster.rotated_box_polygon(
            _float(attrs, "xtl", where),
            _float(attrs, "ytl", where),
            _float(attrs, "xbr", where),
            _float(attrs, "ybr", where),
            float(attrs.get("rotation", 0.0) or 0.0),
        )
        return raster.polygon_rle([corners], height, width), "rle"
    if kind == "ellipse":
        poly = raster.ellipse_polygon(
            _float(attrs, "cx", where),
            _float(attrs, "cy", where),
            _float(attrs, "rx", where),
            _float(attrs, "ry", where),
            float(attrs.get("rotation", 0.0) or 0.0),
        )
        return raster.polygon_rle([poly], height, width), "rle"
    if kind == "mask":
        w, h = _int(attrs, "width", where), _int(attrs, "height", where)
        left, top = _int(attrs, "left", where), _int(attrs, "top", where)
        if "rle" not in attrs:
            raise ValueError(f"{where}: missing attribute 'rle'")
        try:
            box = decode_cvat_rle(attrs["rle"], w, h)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        return box, (left, top)
    raise ValueError(f"{where}: unsupported shape <{kind}>")


def render_shapes(
    shapes: list[_Shape],
    height: int,
    width: int,
    classes: ClassMap,
    stroke_width: float,
    path: str,
    image: str,
) -> np.ndarray:
    """Paint shapes by ascending z_order, then document order, onto a 255 canvas."""
    canvas = raster.blank_canvas(height, width)
    for shape in sorted(shapes, key=lambda s: (s.z_order, s.position)):
        where = f"image {image}: <{shape.kind}>"
        label = shape.attrs.get("label")
        if label is None:
            raise FewshotError(path, f"{where} has no label")
        value = classes.index(label, path)
        try:
            mask, offset = shape_mask(shape.kind, shape.attrs, height, width, stroke_width, where)
        except ValueError as exc:
            raise FewshotError(path, str(exc)) from None
        if offset is None:
            raster.paint(canvas, mask, value)
        elif offset == "rle":
            raster.paint_rle(canvas, mask, value)
        else:
            raster.paste_box(canvas, mask, offset[0], offset[1], value)
    return canvas


def _z_order(attrs: dict[str, str], path: str, where: str) -> int:
    try:
        return int(float(attrs.get("z_order", 0) or 0))
    except ValueError:
        raise FewshotError(path, f"{where}: z_order {attrs['z_order']!r} is not a number") from None


def _image_size(attrs: dict[str, str], path: str, where: str) -> tuple[int, int]:
    try:
        height, width = _int(attrs, "height", where), _int(attrs, "width", where)
    except ValueError as exc:
        raise FewshotError(path, str(exc)) from None
    if height <= 0 or width <= 0:
        raise FewshotError(path, f"{where}: image size {width}x{height} is not positive")
    return height, width


def read_cvat_xml(
    export: str | os.PathLike[str], classes: ClassMap, stroke_width: float = 5.0
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a CVAT for images / for video 1.1 XML export.

    Args:
        export: the ``annotations.xml`` file, or the zip CVAT downloads it in (read in
            place).
        classes: label names -> class indices.
        stroke_width: thickness of polylines and diameter of points, in pixels.

    Yields:
        (image name, (H, W) uint8 class-index mask, 255 where unlabelled), in export order.

    Raises:
        FewshotError: missing or malformed XML, a shape with a bad attribute, an unknown
            label name (each naming the file).
    """
    with open_export(export, _pick_xml, "annotations.xml") as (handle, path):
        yield from _read_xml(handle, path, classes, stroke_width)


def _pick_xml(names: list[str]) -> list[str]:
    named = [n for n in names if n.rsplit("/", 1)[-1] == "annotations.xml"]
    return named or [n for n in names if n.lower().endswith(".xml")]


def _read_xml(
    handle: IO[bytes], path: str, classes: ClassMap, stroke_width: float
) -> Iterator[tuple[str, np.ndarray]]:
    tracks: dict[int, list[_Shape]] = {}
    video_size: tuple[int, int] | None = None
    position = 0
    stack: list[str] = []
    try:
        for event, element in ET.iterparse(handle, events=("start", "end")):
            if event == "start":
                if not stack and element.tag != "annotations":
                    raise FewshotError(path, f"not a CVAT XML export (root <{element.tag}>)")
                stack.append(element.tag)
                continue
            stack.pop()
            tag = element.tag
            if tag == "image" and stack == ["annotations"]:
                name = element.get("name")
                if not name:
                    raise FewshotError(path, f"<image id={element.get('id')!r}> has no name")
                size = _image_size(dict(element.attrib), path, f"image {name}")
                shapes = []
                for child in element:
                    if child.tag in SHAPES:
                        attrs = dict(child.attrib)
                        shapes.append(
                            _Shape(child.tag, attrs, _z_order(attrs, path, name), position)
                        )
                        position += 1
                    elif child.tag not in IGNORED:
                        raise FewshotError(path, f"image {name}: unknown element <{child.tag}>")
                yield name, render_shapes(shapes, *size, classes, stroke_width, path, name)
                element.clear()
            elif tag == "track" and stack == ["annotations"]:
                label = element.get("label")
                for child in element:
                    if child.tag not in SHAPES:
                        continue
                    attrs = dict(child.attrib)
                    if attrs.get("outside", "0") == "1":
                        continue
                    if label is not None:
                        attrs.setdefault("label", label)
                    try:
                        frame = _int(attrs, "frame", f"<track id={element.get('id')!r}>")
                    except ValueError as exc:
                        raise FewshotError(path, str(exc)) from None
                    shape = _Shape(child.tag, attrs, _z_order(attrs, path, "track"), position)
                    tracks.setdefault(frame, []).append(shape)
                    position += 1
                element.clear()
            elif tag == "original_size" and video_size is None:
                sizes = {c.tag: (c.text or "").strip() for c in element}
                video_size = _image_size(sizes, path, "<original_size>")
    except ET.ParseError as exc:
        raise FewshotError(path, f"malformed XML: {exc}") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    if tracks:
        if video_size is None:
            raise FewshotError(path, "video export without <meta><task><original_size>")
        for frame in sorted(tracks):
            name = f"frame_{frame:06d}"
            yield name, render_shapes(tracks[frame], *video_size, classes, stroke_width, path, name)
