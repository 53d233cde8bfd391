"""CVAT for images 1.1 / CVAT for video 1.1 XML exports, of a task or a project.

Shapes read: ``<polygon>``, ``<polyline>`` and ``<points>`` (scribbles, stroked), ``<box>``
(with ``rotation``, degrees clockwise about its centre), ``<ellipse>`` and ``<mask>`` (CVAT's
RLE: row-major runs over the ``left/top/width/height`` box, alternating 0/1, the first run
counting zeros). ``<tag>`` carries no pixels: it is counted, nothing more. Any other element
(``<skeleton>``, ``<cuboid>``, a tag of a newer CVAT) is unknown: an error naming it and the
image, or skipped and counted with ``ReadReport.skip_unknown``. In video exports each
``<track>`` contributes its shape of every frame, except those with ``outside="1"`` (the
object has left the view; a frame where every track is outside is not written, and counted);
frame ``f`` is named ``frame_{f:06d}`` as in CVAT's own frame export.

A project export gives each ``<image>`` a ``subset`` (``Train``, ``Validation``, ...) and
stores it at ``images/<subset>/<name>``; the same name may occur in several subsets, so such
an image is yielded as ``<subset>/<name>``.

Within an image, shapes are painted by ascending ``z_order``, then document order (later
wins), as CVAT draws them. Shapes sharing a ``group_id`` are painted with the label of the
group's largest member, as CVAT's mask export does.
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

# pycocotools' C module: the pixel area of an RLE object without decoding it.
from pycocotools import _mask as coco_mask

from fewshot_seg.core.errors import FewshotError
from label_tools import raster
from label_tools.archive import open_export
from label_tools.names import ClassMap
from label_tools.report import ReadReport

SHAPES = ("polygon", "polyline", "points", "box", "ellipse", "mask")
# Read and counted, but they carry no pixels: image-level tags.
NO_PIXELS = ("tag",)
# Children of <annotations> besides images and tracks.
TOP_LEVEL = ("version", "meta")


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
    fields = rle.split(",")
    if fields and not fields[-1].strip():
        fields.pop()  # a trailing comma
    try:
        # numpy parses the decimal strings itself (spaces allowed): no Python loop per run.
        counts = np.array(fields, dtype=np.int64)
    except ValueError:
        raise ValueError(f"malformed rle {rle[:60]!r}") from None
    return raster.runs_to_mask(counts, height=height, width=width, order="C")


def shape_mask(
    kind: str, attrs: dict[str, str], *, height: int, width: int, stroke_width: float, where: str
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
        return raster.stroke_mask(
            _points(attrs, where), width_px=stroke_width, height=height, width=width
        ), None
    if kind == "points":
        return raster.points_mask(
            _points(attrs, where), width_px=stroke_width, height=height, width=width
        ), None
    if kind == "box":
        corners = raster.rotated_box_polygon(
            _float(attrs, "xtl", where),
            _float(attrs, "ytl", where),
            _float(attrs, "xbr", where),
            _float(attrs, "ybr", where),
            rotation_deg=float(attrs.get("rotation", 0.0) or 0.0),
        )
        return raster.polygon_rle([corners], height, width), "rle"
    if kind == "ellipse":
        poly = raster.ellipse_polygon(
            _float(attrs, "cx", where),
            _float(attrs, "cy", where),
            _float(attrs, "rx", where),
            _float(attrs, "ry", where),
            rotation_deg=float(attrs.get("rotation", 0.0) or 0.0),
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


def _group(attrs: dict[str, str], path: str, where: str) -> int:
    text = attrs.get("group_id", "0") or "0"
    try:
        return int(text)
    except ValueError:
        raise FewshotError(path, f"{where}: group_id {text!r} is not an integer") from None


def _area(mask: Any, offset: Any) -> int:
    """Pixels a rasterised shape covers (a <mask>: its whole box, as datumaro counts it)."""
    if offset == "rle":
        return 0 if mask is None else int(coco_mask.area([mask])[0])
    return int(np.count_nonzero(mask))


def render_shapes(
    shapes: list[_Shape],
    *,
    height: int,
    width: int,
    classes: ClassMap,
    stroke_width: float,
    path: str,
    image: str,
) -> np.ndarray:
    """Paint shapes by ascending z_order, then document order, onto a 255 canvas.

    Shapes sharing a non-zero ``group_id`` are one object: each is painted where it is in
    the order, but all with the label of the group's largest member (by pixels covered; the
    first of equals), as CVAT's mask export (datumaro's ``find_group_leader``) does.
    """
    canvas = raster.blank_canvas(height, width)
    # Members of groups are rasterised once up front (their areas pick the label) and kept.
    rasters: dict[int, tuple[Any, Any]] = {}

    def rasterise(shape: _Shape) -> tuple[Any, Any]:
        cached = rasters.pop(shape.position, None)
        if cached is not None:
            return cached
        where = f"image {image}: <{shape.kind}>"
        try:
            return shape_mask(
                shape.kind,
                shape.attrs,
                height=height,
                width=width,
                stroke_width=stroke_width,
                where=where,
            )
        except ValueError as exc:
            raise FewshotError(path, str(exc)) from None

    labels: dict[int, str] = {}
    groups: dict[int, list[_Shape]] = {}
    for shape in shapes:
        where = f"image {image}: <{shape.kind}>"
        label = shape.attrs.get("label")
        if label is None:
            raise FewshotError(path, f"{where} has no label")
        labels[shape.position] = label
        group = _group(shape.attrs, path, where)
        if group:
            groups.setdefault(group, []).append(shape)
    for members in groups.values():
        if len(members) < 2:
            continue
        areas = []
        for shape in members:
            rasters[shape.position] = rasterise(shape)
            areas.append(_area(*rasters[shape.position]))
        leader = members[int(np.argmax(areas))]  # argmax: the first of equal areas
        for shape in members:
            labels[shape.position] = labels[leader.position]
    for shape in sorted(shapes, key=lambda s: (s.z_order, s.position)):
        value = classes.index(labels[shape.position], path)
        mask, offset = rasterise(shape)
        if offset is None:
            raster.paint(canvas, mask, value)
        elif offset == "rle":
            raster.paint_rle(canvas, mask, value)
        else:
            raster.paste_box(canvas, mask, left=offset[0], top=offset[1], value=value)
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
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    stroke_width: float = 5.0,
    report: ReadReport | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a CVAT for images / for video 1.1 XML export (a task's or a project's).

    Args:
        export: the ``annotations.xml`` file, or the zip CVAT downloads it in (read in
            place).
        classes: label names -> class indices.
        stroke_width: thickness of polylines and diameter of points, in pixels.
        report: counts shapes read and unknown elements skipped; its ``skip_unknown``
            decides whether an unknown element is an error (default: a strict one).

    Yields:
        (image name, (H, W) uint8 class-index mask, 255 where unlabelled), in export order.
        An image of a project export's subset is named ``<subset>/<name>`` (where CVAT
        stores it, under ``images/``), and ``report.subsets`` maps that name to the subset.

    Raises:
        FewshotError: missing or malformed XML, a shape with a bad attribute, an unknown
            label name, an unknown element without ``skip_unknown`` (each naming the file).
    """
    report = ReadReport() if report is None else report
    with open_export(export, _pick_xml, "annotations.xml") as (handle, path):
        yield from _read_xml(handle, path, classes, stroke_width, report)


def _pick_xml(names: list[str]) -> list[str]:
    named = [n for n in names if n.rsplit("/", 1)[-1] == "annotations.xml"]
    return named or [n for n in names if n.lower().endswith(".xml")]


def _image_shapes(
    element: ET.Element, name: str, path: str, report: ReadReport, position: int
) -> list[_Shape]:
    """The shapes of one ``<image>``, counted; unknown children raise or are skipped."""
    shapes = []
    for child in element:
        tag = child.tag
        if tag in SHAPES:
            attrs = dict(child.attrib)
            shapes.append(_Shape(tag, attrs, _z_order(attrs, path, name), position))
            position += 1
            report.read[tag] += 1
        elif tag in NO_PIXELS:
            report.read[tag] += 1
        else:
            report.unknown(path, f"image {name}: unknown element <{tag}>", f"<{tag}>")
    return shapes


def _read_xml(
    handle: IO[bytes], path: str, classes: ClassMap, stroke_width: float, report: ReadReport
) -> Iterator[tuple[str, np.ndarray]]:
    tracks: dict[int, list[_Shape]] = {}
    outside_frames: set[int] = set()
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
            if stack != ["annotations"]:
                if tag == "original_size" and video_size is None:
                    sizes = {c.tag: (c.text or "").strip() for c in element}
                    video_size = _image_size(sizes, path, "<original_size>")
                continue
            if tag == "image":
                name = element.get("name")
                if not name:
                    raise FewshotError(path, f"<image id={element.get('id')!r}> has no name")
                size = _image_size(dict(element.attrib), path, f"image {name}")
                shapes = _image_shapes(element, name, path, report, position)
                position += len(shapes)
                subset = element.get("subset")
                if subset:  # a project export: images/<subset>/<name>
                    name = f"{subset}/{name}"
                    report.subsets[name] = subset
                height, width = size
                yield (
                    name,
                    render_shapes(
                        shapes,
                        height=height,
                        width=width,
                        classes=classes,
                        stroke_width=stroke_width,
                        path=path,
                        image=name,
                    ),
                )
            elif tag == "track":
                position = _track_shapes(element, path, report, tracks, outside_frames, position)
            elif tag == "tag":  # a video frame's tag: no pixels
                report.read[tag] += 1
            elif tag not in TOP_LEVEL:
                report.unknown(path, f"unknown element <{tag}> in <annotations>", f"<{tag}>")
            element.clear()
    except ET.ParseError as exc:
        raise FewshotError(path, f"malformed XML: {exc}") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    outside_frames -= set(tracks)
    if outside_frames:
        report.unwritten["video frames with every track outside"] += len(outside_frames)
    if tracks:
        if video_size is None:
            raise FewshotError(path, "video export without <meta><task><original_size>")
        video_height, video_width = video_size
        for frame in sorted(tracks):
            name = f"frame_{frame:06d}"
            yield (
                name,
                render_shapes(
                    tracks[frame],
                    height=video_height,
                    width=video_width,
                    classes=classes,
                    stroke_width=stroke_width,
                    path=path,
                    image=name,
                ),
            )


def _track_shapes(
    element: ET.Element,
    path: str,
    report: ReadReport,
    tracks: dict[int, list[_Shape]],
    outside_frames: set[int],
    position: int,
) -> int:
    """Add a ``<track>``'s shapes to ``tracks`` by frame; return the next document position.

    Frames where the track is outside go to ``outside_frames``.
    """
    where = f"<track id={element.get('id')!r}>"
    track_attrs = {k: v for k, v in element.attrib.items() if k in ("label", "group_id")}
    for child in element:
        if child.tag not in SHAPES:
            report.unknown(path, f"{where}: unknown element <{child.tag}>", f"<{child.tag}>")
            continue
        attrs = dict(child.attrib)
        try:
            frame = _int(attrs, "frame", where)
        except ValueError as exc:
            raise FewshotError(path, str(exc)) from None
        if attrs.get("outside", "0") == "1":  # the object has left the view
            outside_frames.add(frame)
            continue
        for key, value in track_attrs.items():
            attrs.setdefault(key, value)
        shape = _Shape(child.tag, attrs, _z_order(attrs, path, where), position)
        tracks.setdefault(frame, []).append(shape)
        report.read[child.tag] += 1
        position += 1
    return position
