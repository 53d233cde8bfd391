"""Rasterisation shared by the readers: polygons, boxes, ellipses, strokes and run lengths.

Coordinates are in pixels with the convention of CVAT's own mask export (pycocotools):
integer coordinates are pixel *corners*, so the polygon (2,2)-(6,2)-(6,6)-(2,6) covers
exactly the 4x4 pixels whose centres are 2.5..5.5. Everything drawn is clipped to the canvas:
a shape past the image border is cut there, never an error.

Every canvas is an (H, W) uint8 class-index map that starts at 255 (unlabelled); shapes are
painted into it in order, later shapes winning (:func:`paint`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np

# pycocotools' C module itself: the public pycocotools.mask only offers frPyObjects, which
# takes any first ring of 4 numbers for a box; frPoly / frUncompressedRLE say what is meant.
from pycocotools import _mask as coco_mask

from fewshot_seg.core.ontology import IGNORE_INDEX

# cv2 takes fixed-point coordinates with this many fractional bits: sub-pixel strokes.
_SHIFT = 4
_ONE = 1 << _SHIFT


def blank_canvas(height: int, width: int) -> np.ndarray:
    """(height, width) uint8 canvas, every pixel 255 (unlabelled)."""
    return np.full((int(height), int(width)), IGNORE_INDEX, dtype=np.uint8)


def paint(canvas: np.ndarray, mask: np.ndarray, value: int) -> None:
    """Set ``canvas[mask] = value`` in place; ``mask`` is (H, W) bool/uint8 of the canvas size."""
    canvas[mask.astype(bool, copy=False)] = value


def polygon_rle(rings: Sequence[np.ndarray], height: int, width: int) -> dict | None:
    """The union of polygon rings as one pycocotools RLE object, None when it is empty.

    Args:
        rings: each a flat (2N,) or (N, 2) float array of x, y in pixels (corner convention).
            Rings with fewer than 3 points cover nothing (a 4-number list is a 2-point
            polygon, not a box).
        height: canvas height in pixels.
        width: canvas width in pixels.
    """
    flat = [np.ascontiguousarray(r, dtype=np.double).reshape(-1) for r in rings]
    flat = [r for r in flat if r.size >= 6 and np.isfinite(r).all()]
    if not flat:
        return None
    # frPoly directly (not mask.frPyObjects): frPyObjects takes a first ring of 4 numbers
    # for a bounding box.
    rles = coco_mask.frPoly(flat, height, width)
    return coco_mask.merge(rles, 0) if len(rles) > 1 else rles[0]


def compressed_counts(text: bytes) -> np.ndarray:
    """The run lengths of a compressed COCO RLE string (pycocotools' ``rleFrString``).

    Each number is 5-bit groups, low first, as characters ``48 + group`` with 0x20 marking
    "more follows" and 0x10 in the last group the sign; from the third number on, each is a
    difference to the number two places before.

    Returns:
        (K,) int64 run lengths.

    Raises:
        ValueError: characters outside '0'..'o' or a number cut off at the end.
    """
    c = np.frombuffer(text, dtype=np.uint8).astype(np.int64) - 48
    if c.size == 0:
        return np.zeros(0, dtype=np.int64)
    if ((c < 0) | (c > 63)).any():
        raise ValueError("compressed RLE counts contain characters outside '0'..'o'")
    last = (c & 0x20) == 0
    if not last[-1]:
        raise ValueError("compressed RLE counts end inside a number")
    starts = np.flatnonzero(np.concatenate([[True], last[:-1]]))
    group = np.cumsum(np.concatenate([[0], last[:-1].astype(np.int64)]))
    k = np.arange(c.size) - starts[group]
    if k.max() > 10:
        raise ValueError("compressed RLE count too long")
    values = np.add.reduceat((c & 0x1F) << (5 * k), starts)
    ends = np.flatnonzero(last)
    negative = (c[ends] & 0x10) != 0
    values[negative] -= np.left_shift(1, 5 * (k[ends][negative] + 1))
    counts = values.copy()
    counts[2::2] = np.cumsum(values[2::2])
    if values.size > 3:
        counts[3::2] = values[1] + np.cumsum(values[3::2])
    return counts


def rle_runs(rle: dict) -> np.ndarray:
    """The column-major run lengths of an RLE object: (K,) int64, zeros first.

    ``counts`` may be pycocotools' compressed string (bytes or str) or the runs themselves
    (a list or array).
    """
    counts = rle["counts"]
    if isinstance(counts, str):
        counts = counts.encode("ascii")
    if isinstance(counts, bytes):
        return compressed_counts(counts)
    return np.asarray(counts, dtype=np.int64)


def paint_runs(canvas: np.ndarray, runs: np.ndarray, value: int) -> None:
    """Paint column-major run lengths (zeros first, summing to H*W) into ``canvas`` in place.

    Only the columns between the first and the last labelled pixel are expanded, so a small
    shape costs its own width, not the image's: pycocotools' decode would fill all H*W
    pixels for each shape.
    """
    height = canvas.shape[0]
    runs = np.asarray(runs, dtype=np.int64)
    ones = np.flatnonzero(runs[1::2]) * 2 + 1  # the non-empty runs of ones
    if ones.size == 0:
        return
    ends = np.cumsum(runs)
    starts = ends - runs
    x0 = int(starts[ones[0]]) // height
    x1 = (int(ends[ones[-1]]) - 1) // height + 1
    base, size = x0 * height, (x1 - x0) * height
    lengths = np.clip(ends - base, 0, size) - np.clip(starts - base, 0, size)
    flat = np.repeat((np.arange(runs.size) % 2).astype(bool), lengths)
    canvas[:, x0:x1][flat.reshape(x1 - x0, height).T] = value


def paint_rle(canvas: np.ndarray, rle: dict | None, value: int) -> None:
    """Paint an RLE object of the canvas size (None: nothing) into ``canvas`` in place."""
    if rle is not None:
        paint_runs(canvas, rle_runs(rle), value)


def polygon_mask(rings: Sequence[np.ndarray], height: int, width: int) -> np.ndarray:
    """Union of polygon rings, rasterised exactly as pycocotools (and so CVAT) does.

    Args:
        rings: as for :func:`polygon_rle`.
        height: canvas height in pixels.
        width: canvas width in pixels.

    Returns:
        (height, width) bool mask.
    """
    mask = np.zeros((height, width), dtype=np.uint8)
    paint_rle(mask, polygon_rle(rings, height, width), 1)
    return mask.view(bool)


def rotated_box_polygon(
    xtl: float, ytl: float, xbr: float, ybr: float, *, rotation_deg: float = 0.0
) -> np.ndarray:
    """(4, 2) float corners of a box rotated clockwise (image axes, y down) about its centre."""
    corners = np.array([[xtl, ytl], [xbr, ytl], [xbr, ybr], [xtl, ybr]], dtype=np.float64)
    if rotation_deg:
        centre = corners.mean(axis=0)
        t = np.deg2rad(rotation_deg)
        # With y pointing down this matrix turns clockwise on screen, as CVAT's rotation does.
        rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        corners = (corners - centre) @ rot.T + centre
    return corners


def ellipse_polygon(
    cx: float, cy: float, rx: float, ry: float, *, rotation_deg: float = 0.0
) -> np.ndarray:
    """(N, 2) float polygon approximating an ellipse finely enough that no pixel changes.

    Vertex spacing is under half a pixel; rotation is clockwise in degrees, as in CVAT.
    """
    n = int(np.clip(np.ceil(2 * np.pi * max(rx, ry, 1.0) / 0.5), 32, 20000))
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    pts = np.stack([rx * np.cos(a), ry * np.sin(a)], axis=1)
    if rotation_deg:
        t = np.deg2rad(rotation_deg)
        pts = pts @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T
    return pts + np.array([cx, cy])


def _fixed(points: np.ndarray) -> np.ndarray:
    # Corner convention -> cv2's centre convention (pixel i spans [i, i+1), centre i + 0.5).
    return np.round((np.asarray(points, dtype=np.float64) - 0.5) * _ONE).astype(np.int32)


def stroke_mask(
    points: np.ndarray, *, width_px: float, height: int, width: int, closed: bool = False
) -> np.ndarray:
    """A scribble: a polyline drawn ``width_px`` pixels thick (round joins and caps).

    Args:
        points: (N, 2) float x, y in pixels (corner convention); N = 1 gives a dot.
        width_px: stroke thickness in pixels (>= 1).
        height: canvas height.
        width: canvas width.
        closed: also join the last point to the first.

    Returns:
        (height, width) bool mask.
    """
    out = np.zeros((height, width), dtype=np.uint8)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return out.astype(bool)
    thickness = max(1, int(round(width_px)))
    fixed = _fixed(pts)
    if len(pts) == 1 or thickness > 1:
        # Discs at the vertices give the round caps and joins a brush leaves.
        radius = max(0, int(round((width_px / 2.0 - 0.5) * _ONE)))
        for x, y in fixed:
            cv2.circle(out, (int(x), int(y)), radius, 1, -1, cv2.LINE_8, _SHIFT)
    if len(pts) > 1:
        cv2.polylines(out, [fixed.reshape(-1, 1, 2)], closed, 1, thickness, cv2.LINE_8, _SHIFT)
    return out.astype(bool)


def points_mask(points: np.ndarray, *, width_px: float, height: int, width: int) -> np.ndarray:
    """Separate dots of diameter ``width_px`` at (N, 2) x, y points: (height, width) bool."""
    out = np.zeros((height, width), dtype=np.uint8)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    radius = max(0, int(round((width_px / 2.0 - 0.5) * _ONE)))
    for x, y in _fixed(pts[np.isfinite(pts).all(axis=1)]):
        cv2.circle(out, (int(x), int(y)), radius, 1, -1, cv2.LINE_8, _SHIFT)
    return out.astype(bool)


def runs_to_mask(
    counts: np.ndarray, *, height: int, width: int, order: Literal["C", "F"] = "C"
) -> np.ndarray:
    """Decode alternating run lengths (the first run counts zeros) into a mask.

    Args:
        counts: (K,) non-negative int run lengths summing to height * width.
        height: the mask's height.
        width: the mask's width.
        order: "C" for row-major runs (CVAT), "F" for column-major (COCO).

    Returns:
        (height, width) bool mask.

    Raises:
        ValueError: negative runs or a total other than height * width.
    """
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    if (counts < 0).any() or int(counts.sum()) != height * width:
        raise ValueError(
            f"run lengths sum to {int(counts.sum())}, expected {height}x{width}={height * width}"
        )
    values = (np.arange(counts.size) % 2).astype(bool)
    flat = np.repeat(values, counts)
    return flat.reshape((height, width), order=order)


def paste_box(canvas: np.ndarray, box_mask: np.ndarray, *, left: int, top: int, value: int) -> None:
    """Paint a (h, w) bool mask whose top-left pixel is (left, top) into ``canvas``, clipped."""
    height, width = canvas.shape
    h, w = box_mask.shape
    x0, y0 = max(0, left), max(0, top)
    x1, y1 = min(width, left + w), min(height, top + h)
    if x0 >= x1 or y0 >= y1:
        return
    sub = box_mask[y0 - top : y1 - top, x0 - left : x1 - left]
    canvas[y0:y1, x0:x1][sub] = value
