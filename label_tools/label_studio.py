"""Label Studio JSON export (the full "JSON" format: a list of tasks).

From each task the latest annotation that was not cancelled is read. A region is either one
``<kind>labels`` result (``rectanglelabels``, ``ellipselabels``, ``polygonlabels``,
``keypointlabels``, ``brushlabels``: a ``<RectangleLabels>``-style control) or a tool result
(``rectangle``, ``ellipse``, ``polygon``, ``keypoint``, ``brush``, ``magicwand``) joined by
its ``id`` to the ``labels`` result of a ``<Labels>`` control. Geometry, all in percent of
the image size: ``brush`` / ``magicwand`` Label Studio's RLE of an RGBA W*H*4 array whose
alpha is the mask (labelled where alpha >= :data:`BRUSH_ALPHA`); ``polygon`` points;
``rectangle`` x, y, width, height, ``rotation`` degrees clockwise about the top-left corner;
``ellipse`` centre x, y, radiusX, radiusY, ``rotation`` degrees clockwise about the centre;
``keypoint`` a dot of ``stroke_width``. Regions are painted in order, later winning.

``data.image`` may be a list (a multi-image task): each entry is an image of its own and a
result belongs to entry ``item_index``. Results without ``original_width`` /
``original_height`` (older exports) take the size of the image file, when the caller can
find it. Classification results (choices, text, ...) carry no pixels and are counted only;
any other result type, a tool region without a label, or a ``labels`` result without a
region is an unknown element (see :class:`~label_tools.report.ReadReport`).
"""

from __future__ import annotations

import os
import re
import urllib.parse
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from fewshot_seg.core.errors import FewshotError
from label_tools import raster
from label_tools.coco import read_json
from label_tools.names import ClassMap
from label_tools.report import ReadReport

# A region drawn with a <XLabels> control: one result of type "xlabels", labels inside.
LABELLED = {
    "rectanglelabels": "rectangle",
    "ellipselabels": "ellipse",
    "polygonlabels": "polygon",
    "keypointlabels": "keypoint",
    "brushlabels": "brush",
}
# A region drawn with a tool tag and labelled by a <Labels> control: a result of the tool's
# type and a "labels" result with the same id.
TOOLS = ("rectangle", "ellipse", "polygon", "keypoint", "brush", "magicwand")
# Results that carry no pixels (whole-image or per-region classifications): counted only.
NO_PIXELS = ("choices", "textarea", "rating", "taxonomy", "number", "datetime", "relation")
# Alpha at or above which a pixel of a brush (or magic wand) mask is labelled: Label Studio
# draws brush strokes anti-aliased, and its own converter thresholds at the middle.
BRUSH_ALPHA = 128
# Label Studio prefixes uploaded files with 8 hex digits and a dash.
UPLOAD_PREFIX = re.compile(r"^[0-9a-f]{8}-(.+)$")


def decode_brush_rle(rle: list[int] | bytes, length: int) -> np.ndarray:
    """Decode Label Studio's brush RLE (as ``label_studio_converter.brush.decode_rle``).

    The stream, big-endian bits: 32 bits value count, 5 bits word size - 1, four 4-bit run
    size classes - 1; then blocks of 1 flag bit, 2 bits size class, that many bits run
    length - 1, and either one value (flag 1: a run) or that many literal values (flag 0).

    Args:
        rle: the bytes (a list of ints 0..255 in the JSON).
        length: the expected number of values (width * height * 4).

    Returns:
        (length,) uint8 values.

    Raises:
        ValueError: a malformed or truncated stream, or one of another length.
    """
    try:
        data = np.frombuffer(bytes(rle), dtype=np.uint8)
    except (TypeError, ValueError):
        raise ValueError("brush rle must be a list of bytes 0..255") from None
    # A '0'/'1' string makes each field one int(..., 2) call instead of a loop over bits.
    bits = (np.unpackbits(data) + ord("0")).tobytes().decode("ascii")
    pos = 0

    def read(size: int) -> int:
        nonlocal pos
        if pos + size > len(bits):
            raise ValueError("brush rle is truncated")
        value = int(bits[pos : pos + size], 2) if size else 0
        pos += size
        return value

    num = read(32)
    if num != length:
        raise ValueError(f"brush rle holds {num} values, expected {length} (W*H*4)")
    word = read(5) + 1
    sizes = [read(4) + 1 for _ in range(4)]
    starts: list[int] = []
    values: list[int] = []
    i = 0
    while i < num:
        is_run = read(1)
        j = i + 1 + read(sizes[read(2)])
        if j > num:
            raise ValueError("brush rle runs past its length")
        if is_run:
            starts.append(i)
            values.append(read(word))
        else:
            for k in range(i, j):
                starts.append(k)
                values.append(read(word))
        i = j
    out = np.zeros(num, dtype=np.uint8)
    if starts:
        bounds = np.append(np.asarray(starts, dtype=np.int64), num)
        out = np.repeat(np.asarray(values, dtype=np.int64), np.diff(bounds)).astype(np.uint8)
    return out


def task_image_names(task: dict[str, Any]) -> list[str]:
    """The images of a task: its ``data.image`` URL(s) reduced to file paths, in order."""
    data = task.get("data") or {}
    url = data.get("image")
    if url is None:
        strings = [v for v in data.values() if isinstance(v, str)]
        url = strings[0] if len(strings) == 1 else None
    urls = url if isinstance(url, list) else [url]
    if not urls or not all(isinstance(u, str) and u for u in urls):
        raise ValueError("task has no data.image")
    return [_url_path(str(u)) for u in urls]


def _url_path(url: str) -> str:
    parsed = urllib.parse.urlparse(url)
    query = urllib.parse.parse_qs(parsed.query)
    if "d" in query:  # local storage: /data/local-files/?d=folder/name.jpg
        return query["d"][0]
    return urllib.parse.unquote(parsed.path).lstrip("/")


def region_mask(
    kind: str, value: dict[str, Any], *, height: int, width: int, stroke: float
) -> np.ndarray:
    """Rasterise one region's geometry.

    Args:
        kind: one of :data:`TOOLS`.
        value: the result's ``value`` (percent coordinates; brush RLE).
        height: the image height in pixels.
        width: the image width in pixels.
        stroke: keypoint diameter in pixels.

    Returns:
        (height, width) bool mask.

    Raises:
        KeyError, TypeError, ValueError: missing or malformed geometry.
    """
    if kind in ("brush", "magicwand"):
        if value.get("format", "rle") != "rle" or "rle" not in value:
            raise ValueError(f"{kind} result without rle")
        rgba = decode_brush_rle(value["rle"], width * height * 4).reshape(height, width, 4)
        return rgba[:, :, 3] >= BRUSH_ALPHA
    scale = np.array([width / 100.0, height / 100.0])
    if kind == "polygon":
        points = np.asarray(value["points"], dtype=np.float64).reshape(-1, 2) * scale
        return raster.polygon_mask([points], height, width)
    if kind == "rectangle":
        x, y = float(value["x"]) * scale[0], float(value["y"]) * scale[1]
        w, h = float(value["width"]) * scale[0], float(value["height"]) * scale[1]
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
        t = np.deg2rad(float(value.get("rotation", 0.0) or 0.0))
        corners = corners @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T
        return raster.polygon_mask([corners + [x, y]], height, width)
    if kind == "ellipse":
        poly = raster.ellipse_polygon(
            float(value["x"]) * scale[0],
            float(value["y"]) * scale[1],
            float(value["radiusX"]) * scale[0],
            float(value["radiusY"]) * scale[1],
            rotation_deg=float(value.get("rotation", 0.0) or 0.0),
        )
        return raster.polygon_mask([poly], height, width)
    if kind == "keypoint":
        point = np.array([[float(value["x"]), float(value["y"])]]) * scale
        return raster.points_mask(point, width_px=stroke, height=height, width=width)
    raise ValueError(f"unsupported region kind {kind!r}")


@dataclass
class _Region:
    """One region of an annotation: its geometry result and its labels, joined by id."""

    key: str
    geometry: dict[str, Any] | None = None
    kind: str = ""
    labels: list[Any] | None = None


def _regions(results: list[Any], path: str, where: str, report: ReadReport) -> list[_Region]:
    """Join an annotation's results into regions by ``id``, in order of first appearance.

    Count the results without pixels, report the unknown ones.
    """
    regions: dict[str, _Region] = {}
    for number, result in enumerate(results):
        if not isinstance(result, dict):
            raise FewshotError(path, f"{where}: result {number} is not an object")
        kind = result.get("type")
        key = str(result.get("id", f"#{number}"))
        r_where = f"{where}: result {key}"
        if kind in NO_PIXELS:
            report.read[kind] += 1
            continue
        if kind not in LABELLED and kind not in TOOLS and kind != "labels":
            report.unknown(path, f"{r_where}: unknown result type {kind!r}", f"type {kind}")
            continue
        region = regions.setdefault(key, _Region(key))
        value = result.get("value")
        if not isinstance(value, dict):
            raise FewshotError(path, f"{r_where}: no value")
        if kind in LABELLED or kind == "labels":
            labels = value.get(kind)
            if not isinstance(labels, list) or not labels:
                raise FewshotError(path, f"{r_where}: no label")
            region.labels = labels
        if kind in LABELLED or kind in TOOLS:
            if region.geometry is not None:
                raise FewshotError(path, f"{r_where}: a second geometry for region {key}")
            region.geometry, region.kind = result, str(LABELLED.get(kind, kind))
    kept = []
    for region in regions.values():
        r_where = f"{where}: result {region.key}"
        if region.geometry is None:
            report.unknown(path, f"{r_where}: a labels result without a region", "labels alone")
        elif region.labels is None:
            report.unknown(
                path,
                f"{r_where}: a {region.kind} region without a label",
                f"{region.kind} unlabelled",
            )
        else:
            kept.append(region)
    return kept


# image path -> (height, width) of its file, None when it cannot be found.
ImageSize = Callable[[str], tuple[int, int] | None]


def _region_size(
    result: dict[str, Any], name: str, image_size: ImageSize | None
) -> tuple[int, int]:
    if "original_height" in result and "original_width" in result:
        return int(result["original_height"]), int(result["original_width"])
    size = image_size(name) if image_size is not None else None
    if size is None:
        raise ValueError(
            "missing 'original_width' / 'original_height', and no image file found under "
            "--images to take the size from"
        )
    return size


def read_label_studio(
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    stroke_width: float = 5.0,
    report: ReadReport | None = None,
    image_size: ImageSize | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a Label Studio JSON export.

    Args:
        export: the JSON file.
        classes: label names -> class indices.
        stroke_width: keypoint diameter in pixels.
        report: counts regions read by kind and results without pixels by type; unknown
            results and unlabelled regions raise or are skipped (see the module docstring).
        image_size: image path (as yielded) -> (height, width) of the image file or None,
            for results without ``original_width`` / ``original_height``.

    Yields:
        (the image path from its URL, (H, W) uint8 class-index mask), for every image of a
        task whose annotation has at least one region.

    Raises:
        FewshotError: malformed JSON or results, unknown label names, unknown elements
            without ``skip_unknown`` (naming the file).
    """
    report = ReadReport() if report is None else report
    path = str(export)
    tasks = read_json(path)
    if isinstance(tasks, dict):
        tasks = [tasks]
    if not isinstance(tasks, list):
        raise FewshotError(path, "not a Label Studio export (expected a list of tasks)")
    for number, task in enumerate(tasks):
        where = f"task {task.get('id', number) if isinstance(task, dict) else number}"
        if not isinstance(task, dict):
            raise FewshotError(path, f"{where} is not an object")
        annotations = [
            a
            for a in task.get("annotations") or []
            if isinstance(a, dict) and not a.get("was_cancelled")
        ]
        try:
            names = task_image_names(task)
        except ValueError as exc:
            raise FewshotError(path, f"{where}: {exc}") from None
        if not annotations:
            report.unwritten["images without an annotation"] += len(names)
            continue
        results = annotations[-1].get("result") or []
        regions = _regions(results, path, f"{where} ({', '.join(names)})", report)
        canvases: dict[int, np.ndarray] = {}
        for region in regions:
            result = region.geometry
            assert result is not None
            r_where = f"{where}: result {region.key}"
            try:
                item = int(result.get("item_index") or 0)
                if not 0 <= item < len(names):
                    raise ValueError(f"item_index {item} but the task has {len(names)} images")
                r_where = f"{where} ({names[item]}): result {region.key}"
                height, width = _region_size(result, names[item], image_size)
                canvas = canvases.get(item)
                if canvas is None:
                    canvas = canvases[item] = raster.blank_canvas(height, width)
                if canvas.shape != (height, width):
                    raise ValueError("original size differs from the image's other results")
                mask = region_mask(
                    region.kind, result["value"], height=height, width=width, stroke=stroke_width
                )
            except (KeyError, TypeError, ValueError) as exc:
                detail = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
                raise FewshotError(path, f"{r_where}: {detail}") from None
            assert region.labels  # regions without labels were dropped above
            raster.paint(canvas, mask, classes.index(str(region.labels[0]), path))
            report.read[region.kind] += 1
        report.unwritten["images without a region"] += len(names) - len(canvases)
        for item in sorted(canvases):
            yield names[item], canvases[item]
