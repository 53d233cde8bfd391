"""Label Studio JSON export (the full "JSON" format: a list of tasks).

Results read, from each task's latest annotation that was not cancelled:
``brushlabels`` (Label Studio's brush RLE, decoding to an RGBA W*H*4 array whose alpha
channel is the mask, threshold 128), ``polygonlabels`` (points in percent of the image
size), ``rectanglelabels`` (x, y, width, height in percent, ``rotation`` degrees clockwise
about the top-left corner) and ``keypointlabels`` (dots of ``stroke_width``). Other result
types (choices, text) carry no pixels. Results are painted in order, later winning.
"""

from __future__ import annotations

import os
import re
import urllib.parse
from collections.abc import Iterator
from typing import Any

import numpy as np

from fewshot_seg.errors import FewshotError
from label_tools import raster
from label_tools.coco import read_json
from label_tools.names import ClassMap

_LABEL_KEYS = {
    "brushlabels": "brushlabels",
    "polygonlabels": "polygonlabels",
    "rectanglelabels": "rectanglelabels",
    "keypointlabels": "keypointlabels",
}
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


def task_image_name(task: dict[str, Any]) -> str:
    """The image of a task: its ``data.image`` URL reduced to a file path."""
    data = task.get("data") or {}
    url = data.get("image")
    if url is None:
        strings = [v for v in data.values() if isinstance(v, str)]
        url = strings[0] if len(strings) == 1 else None
    if not isinstance(url, str) or not url:
        raise ValueError("task has no data.image")
    parsed = urllib.parse.urlparse(url)
    query = urllib.parse.parse_qs(parsed.query)
    if "d" in query:  # local storage: /data/local-files/?d=folder/name.jpg
        return query["d"][0]
    return urllib.parse.unquote(parsed.path).lstrip("/")


def _result_mask(result: dict[str, Any], height: int, width: int, stroke: float) -> np.ndarray:
    kind = result["type"]
    value = result.get("value") or {}
    if kind == "brushlabels":
        if value.get("format", "rle") != "rle" or "rle" not in value:
            raise ValueError("brush result without rle")
        rgba = decode_brush_rle(value["rle"], width * height * 4).reshape(height, width, 4)
        return rgba[:, :, 3] >= 128
    scale = np.array([width / 100.0, height / 100.0])
    if kind == "polygonlabels":
        points = np.asarray(value["points"], dtype=np.float64).reshape(-1, 2) * scale
        return raster.polygon_mask([points], height, width)
    if kind == "rectanglelabels":
        x, y = float(value["x"]) * scale[0], float(value["y"]) * scale[1]
        w, h = float(value["width"]) * scale[0], float(value["height"]) * scale[1]
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
        t = np.deg2rad(float(value.get("rotation", 0.0) or 0.0))
        corners = corners @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T
        return raster.polygon_mask([corners + [x, y]], height, width)
    if kind == "keypointlabels":
        point = np.array([[float(value["x"]), float(value["y"])]]) * scale
        return raster.points_mask(point, stroke, height, width)
    raise ValueError(f"unsupported result type {kind!r}")


def read_label_studio(
    export: str | os.PathLike[str], classes: ClassMap, stroke_width: float = 5.0
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a Label Studio JSON export.

    Yields:
        (the task's image path from its URL, (H, W) uint8 class-index mask), for every task
        with a usable annotation.

    Raises:
        FewshotError: malformed JSON or results, unknown label names (naming the file).
    """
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
            name = task_image_name(task)
        except ValueError as exc:
            raise FewshotError(path, f"{where}: {exc}") from None
        if not annotations:
            continue
        results = [
            r
            for r in annotations[-1].get("result") or []
            if isinstance(r, dict) and r.get("type") in _LABEL_KEYS
        ]
        canvas = None
        for r_number, result in enumerate(results):
            r_where = f"{where} ({name}): result {result.get('id', r_number)}"
            try:
                height, width = int(result["original_height"]), int(result["original_width"])
                labels = result["value"][_LABEL_KEYS[result["type"]]]
                if not isinstance(labels, list) or not labels:
                    raise ValueError("no label")
                if canvas is None:
                    canvas = raster.blank_canvas(height, width)
                if canvas.shape != (height, width):
                    raise ValueError("original size differs from the task's other results")
                mask = _result_mask(result, height, width, stroke_width)
            except (KeyError, TypeError, ValueError) as exc:
                detail = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
                raise FewshotError(path, f"{r_where}: {detail}") from None
            raster.paint(canvas, mask, classes.index(str(labels[0]), path))
        if canvas is not None:
            yield name, canvas
