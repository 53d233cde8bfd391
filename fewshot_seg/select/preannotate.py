"""Pre-annotations from a model's prediction: confident regions as polygons for CVAT / LabelMe.

A labeller given pre-annotations only corrects and erases, so labels stay sparse and coarse.
The input is the class map of :func:`fewshot_seg.evaluate.predict.class_map` (255 below the
0.5 confidence rule); every 4-connected region of one class becomes one polygon, simplified,
small regions dropped. :mod:`label_tools.writers` writes them as CVAT XML and LabelMe JSON.

Pixel convention. Polygon vertices are x, y in pixels with integer coordinates at pixel
*corners* (pixel (i, j) covers [j, j+1] x [i, i+1]), as CVAT, LabelMe and
:mod:`label_tools.raster` (pycocotools) use them. Contours are traced on the class mask
upsampled 2x, whose pixel centres map back to ``(x_up + 0.5) / 2``: an unsimplified outline
runs a quarter pixel inside the region's pixel edges, so the region's pixel centres are inside
it, all others outside, none on it, and rasterising it with the readers gives back the region
exactly (tested); simplification (``cv2.approxPolyDP``, ``epsilon_px`` in original pixels)
moves the outline by at most ``epsilon_px``.

Holes and z_order. CVAT / LabelMe polygons have no holes, so each polygon is the region's
outer outline, holes filled in; what lies in a hole is drawn over it by polygons of a higher
``z_order``. ``z_order`` is the region's nesting depth: 0 for regions inside no other region,
d + 1 for a region inside a region of depth d (a rock in grass comes back as a rock). Holes
that the model left unassigned (255) and that are at least ``min_area_px`` big cannot be
expressed as holes; with ``unsure_holes`` (the default) each becomes a polygon labelled
``ignore`` above its container, which ``fewshot ingest`` paints as unlabelled (the name
``ignore`` needs no ``--label-map``; a CVAT task needs a label of that name to import them).
Without them the container's class fills the hole: on the synthetic views of the tests
(simulated segmenter, about 6% of the pixels unassigned) that labelled 0.1-0.6% of the
covered pixels that the model left unassigned (exact outlines, no region dropped), mostly
the unsure bands between a region and the regions nested in it. Unassigned
pixels inside no polygon need no shape (the readers start at 255).

OpenCV rather than scikit-image. ``skimage.measure.find_contours`` (marching squares at 0.5)
with ``approximate_polygon`` traces the same outlines (rasterised back: the same pixels) but
has no border hierarchy, and ``benchmarks/bench_skimage.py`` measures it 1.7-2.9x slower
(exact outlines) and 8.6-8.9x slower (the default 1 px simplification) than ``findContours``
+ ``approxPolyDP`` on the same regions; the polygons are made for every frame ``fewshot
select`` picks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fewshot_seg.core.ontology import IGNORE_INDEX


@dataclass(frozen=True, eq=False)
class Polygon:
    """One confident region as a polygon.

    Attributes:
        class_index: ontology class index, or 255 for an unassigned hole (label ``ignore``).
        points: (N, 2) float32 x, y vertices in pixels, corner convention (module docstring),
            N >= 3, read-only.
        area_px: pixels of the connected region (4-connectivity) it outlines, holes
            excluded: what ``min_area_px`` is compared with.
        z_order: nesting depth; draw by ascending z_order (later wins).
    """

    class_index: int
    points: np.ndarray
    area_px: int
    z_order: int


def _upsample2(mask: np.ndarray) -> np.ndarray:
    """(H, W) uint8 -> (2H, 2W), each pixel a 2x2 block."""
    return np.repeat(np.repeat(mask, 2, axis=0), 2, axis=1)


def _regions(mask: np.ndarray, min_area_px: float) -> list[tuple[int, np.ndarray]]:
    """(pixels, exact outline) of each 4-connected region of a mask.

    ``mask`` is (H, W) uint8; regions of fewer than ``min_area_px`` pixels are left out;
    outlines are (N, 1, 2) int32 contours on the 2x grid.

    Regions are 4-connected so that nesting is consistent across classes: a 4-connected
    region lies wholly inside a hole of another region or wholly outside it. (With
    8-connected regions, where two classes cross diagonally in a 2x2 checkerboard each
    would enclose the other.) Each region is traced alone, in its bounding box padded by a
    pixel, as OpenCV's external border of the outline's hierarchy: what fills its holes
    are other regions, drawn above it.
    """
    count, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    found = []
    for k in np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= max(min_area_px, 1)):
        if k == 0:
            continue  # the background of the mask
        x, y, w, h, pixels = (int(v) for v in stats[k])
        crop = np.pad((components[y : y + h, x : x + w] == k).view(np.uint8), 1)
        contours, _ = cv2.findContours(
            _upsample2(crop),
            cv2.RETR_EXTERNAL,
            cv2.CHAIN_APPROX_SIMPLE,
            offset=(2 * x - 2, 2 * y - 2),
        )
        # One region, one external border (a 4-connected set is 8-connected too).
        found.append((pixels, max(contours, key=len)))
    return found


def confident_polygons(
    classes: np.ndarray,
    *,
    num_classes: int,
    epsilon_px: float = 1.0,
    min_area_px: float = 64,
    unsure_holes: bool = True,
) -> list[Polygon]:
    """Polygons of the confident regions of a class map.

    Args:
        classes: (H, W) uint8 class indices, 255 below the confidence rule.
        num_classes: classes of the ontology; other values than 0..C-1 and 255 are an error.
        epsilon_px: simplification tolerance of ``cv2.approxPolyDP``, in pixels (0: exact).
        min_area_px: regions of fewer pixels are dropped (and so are unassigned holes).
        unsure_holes: mark unassigned holes in a region with ``ignore`` polygons (255).

    Returns:
        Polygons sorted by ascending z_order, larger outlines first within one z_order.

    Raises:
        ValueError: ``classes`` is not 2-D uint8 or holds values outside the ontology.
    """
    classes = np.asarray(classes)
    if classes.ndim != 2 or classes.dtype != np.uint8:
        raise ValueError(f"classes must be (H, W) uint8, got {classes.shape} {classes.dtype}")
    if epsilon_px < 0 or min_area_px < 0:
        raise ValueError("epsilon_px and min_area_px must be >= 0")
    counts = np.bincount(classes.ravel(), minlength=256)
    if counts[num_classes:IGNORE_INDEX].any():
        raise ValueError(f"class map holds values >= {num_classes} other than {IGNORE_INDEX}")
    values = [int(v) for v in np.flatnonzero(counts[:num_classes])]
    if unsure_holes and counts[IGNORE_INDEX]:
        values.append(IGNORE_INDEX)
    # (filled outline area, value, region pixels, exact outline) of every kept region.
    regions: list[tuple[float, int, int, np.ndarray]] = []
    for value in values:
        for pixels, contour in _regions((classes == value).view(np.uint8), min_area_px):
            regions.append((cv2.contourArea(contour), value, pixels, contour))
    # Painter's order: an outline inside another is strictly smaller, so drawing larger
    # outlines first and reading the depth already painted under a region gives its depth.
    regions.sort(key=lambda r: -r[0])
    depth = np.full((2 * classes.shape[0], 2 * classes.shape[1]), -1, dtype=np.int32)
    polygons: list[Polygon] = []
    for _, value, pixels, contour in regions:
        x_up, y_up = contour[0, 0]
        z = int(depth[y_up, x_up]) + 1
        if value == IGNORE_INDEX and z == 0:
            continue  # unassigned and inside no polygon: already 255 on the reader's canvas
        cv2.drawContours(depth, [contour], 0, z, thickness=-1)
        simple = cv2.approxPolyDP(contour, 2.0 * epsilon_px, True) if epsilon_px else contour
        if len(simple) < 3:
            continue
        points = ((simple.reshape(-1, 2).astype(np.float32) + 0.5) / 2.0).astype(np.float32)
        points.setflags(write=False)
        polygons.append(Polygon(value, points, pixels, z))
    polygons.sort(key=lambda p: p.z_order)  # stable: larger outlines first within a level
    return polygons


def rasterise(polygons: list[Polygon], height: int, width: int) -> np.ndarray:
    """(H, W) uint8 class map of pre-annotations as a labelling tool shows them.

    Polygons are painted by ascending ``z_order`` (later wins) with the readers' rasteriser
    (:mod:`label_tools.raster`, pycocotools: CVAT's own), ``ignore`` polygons as 255;
    pixels in no polygon are 255.
    """
    from label_tools import raster

    canvas = raster.blank_canvas(height, width)
    for polygon in sorted(polygons, key=lambda p: p.z_order):
        rle = raster.polygon_rle([polygon.points], height, width)
        raster.paint_rle(canvas, rle, polygon.class_index)
    return canvas


def preannotation_score(preannotated: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """What a labeller saves: the share pre-annotated and how much of it is right.

    Args:
        preannotated: (H, W) uint8 pre-annotation classes (:func:`rasterise`), 255 = none.
        truth: (H, W) uint8 true classes of the same ontology, 255 = unlabelled.

    Returns:
        ``(share, accuracy)``: the share of the frame's pixels pre-annotated (0..1), and the
        share of the pre-annotated pixels with a true class whose class is right (0..1; NaN
        when none is pre-annotated).
    """
    covered = preannotated != IGNORE_INDEX
    judged = covered & (truth != IGNORE_INDEX)
    share = float(covered.mean()) if covered.size else 0.0
    if not judged.any():
        return share, float("nan")
    return share, float((preannotated[judged] == truth[judged]).mean())
