"""scikit-image against the code it could replace here: the same inputs, timed in one run.

1. Water plane (``fewshot_seg.mapping.water``): ``fit_plane_ransac``, which runs
   ``skimage.measure.ransac`` with a plane model (one hypothesis per Python iteration), against
   the one-pass numpy scorer it replaced (every hypothesis as a column of one (N, H) distance
   matrix, kept here as the reference), each as the module runs it: the same points, 256
   hypotheses, scored on a seeded sample of at most 10,000 points (scikit-image; see
   ``fit_plane_ransac`` for why) or 20,000 (numpy), then a least-squares refit. Reported:
   time ratio skimage / numpy, the angle between the two planes, the inliers they disagree
   on, and each plane's error against the true one.
2. Pre-annotation polygons (``fewshot_seg.select.preannotate``): OpenCV's tracing as the module
   does it (``findContours`` on the region upsampled 2x, ``approxPolyDP``) against
   ``skimage.measure.find_contours`` (marching squares at 0.5) + ``approximate_polygon``, region
   by region on the same class maps. Reported: time ratio skimage / OpenCV, vertices, and the
   pixels where the polygon, rasterised by the project's readers (pycocotools), differs from
   the region with its holes filled.
3. Morphology (``fewshot_seg.labels.sparsify.interior_mask``): grey erosion and dilation of a
   label image by a disc with ``cv2.erode`` / ``cv2.dilate`` against
   ``skimage.morphology.erosion`` / ``dilation`` and ``skimage.filters.rank.minimum`` /
   ``maximum``. Reported: time ratios and whether the results are identical.

Times are the fastest of ``--repeats`` (a shared machine only ever adds time).

    python benchmarks/bench_skimage.py [--quick] [--repeats 5]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from skimage import filters, measure, morphology

from fewshot_seg.labels.sparsify import disc
from fewshot_seg.mapping.water import Plane, _fit_least_squares, fit_plane_ransac
from fewshot_seg.select.preannotate import _regions
from label_tools import raster

# ------------------------------------------------------------------------------------ timing


def fastest(repeats: int, run: Callable[..., Any], *args: Any) -> tuple[float, Any]:
    """(the fastest wall time of ``repeats`` calls ``run(*args)`` in seconds, the last result)."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = run(*args)
        best = min(best, time.perf_counter() - start)
    return best, result


# ------------------------------------------------------------------------------- water plane


def numpy_plane_fit(
    points: np.ndarray, threshold: float = 0.05, hypotheses: int = 256, seed: int = 0
) -> tuple[Plane, np.ndarray] | None:
    """The reference: every hypothesis scored in one (sample, hypotheses) matrix product.

    That is what ``fit_plane_ransac`` did before scikit-image; then the same refit.
    """
    rng = np.random.default_rng(seed)
    sample = points
    if len(points) > 20000:
        sample = points[rng.choice(len(points), 20000, replace=False)]
    triples = sample[rng.integers(0, len(sample), size=(hypotheses, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-9
    normals = normals[good] / norms[good, None]
    offsets = np.einsum("hk,hk->h", normals, triples[good, 0])
    scores = (np.abs(sample @ normals.T - offsets[None, :]) < threshold).sum(axis=0)
    best = int(np.argmax(scores))
    inliers = np.abs(points @ normals[best] - offsets[best]) < threshold
    plane = _fit_least_squares(points[inliers])
    return plane, np.abs(plane.distance(points)) < threshold


def water_scene(count: int, outliers: str, seed: int) -> tuple[np.ndarray, Plane]:
    """(count, 3) stereo water points: a tilted plane with 1 cm noise, and 30% outliers.

    The outliers are either ``spray`` (uniform within 0.5 m of the surface) or ``bank`` (20%
    on a steeper plane beside it, 10% spray).
    """
    rng = np.random.default_rng(seed)
    normal = np.array([0.03, -0.02, 1.0])
    normal /= np.linalg.norm(normal)
    truth = Plane(normal, 0.4)
    n_water = int(0.7 * count)
    xy = rng.uniform(-15.0, 15.0, (count, 2))
    z = (truth.offset - xy @ normal[:2]) / normal[2]
    z[:n_water] += rng.normal(0.0, 0.01, n_water)
    n_bank = int(0.2 * count) if outliers == "bank" else 0
    bank = slice(n_water, n_water + n_bank)
    z[bank] += 0.3 + 0.25 * (xy[bank, 0] + 15.0)  # a slope rising from the water's edge
    spray = slice(n_water + n_bank, count)
    z[spray] += rng.uniform(-0.5, 0.5, count - n_water - n_bank)
    return np.column_stack([xy, z]), truth


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0))))


def bench_water(repeats: int, sizes: list[int]) -> list[dict]:
    rows = []
    for count in sizes:
        for outliers in ("spray", "bank"):
            points, truth = water_scene(count, outliers, seed=count)
            numpy_s, (numpy_plane, numpy_in) = fastest(repeats, numpy_plane_fit, points)
            skimage_s, (plane, inliers) = fastest(repeats, fit_plane_ransac, points)
            rows.append(
                {
                    "points": count,
                    "outliers": outliers,
                    "numpy_ms": round(1e3 * numpy_s, 2),
                    "skimage_ms": round(1e3 * skimage_s, 2),
                    "ratio": round(skimage_s / numpy_s, 3),
                    "angle_between_deg": round(angle_deg(plane.normal, numpy_plane.normal), 5),
                    "inliers_skimage": int(inliers.sum()),
                    "inliers_numpy": int(numpy_in.sum()),
                    "inliers_differ": int((inliers != numpy_in).sum()),
                    "error_deg_skimage": round(angle_deg(plane.normal, truth.normal), 5),
                    "error_deg_numpy": round(angle_deg(numpy_plane.normal, truth.normal), 5),
                }
            )
    return rows


# ---------------------------------------------------------------------------------- polygons


def class_map(seed: int, height: int, width: int) -> np.ndarray:
    """(H, W) uint8 classes 0..5: overlapping filled ellipses (nested regions, holes)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((height, width), np.uint8)
    for _ in range(40):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        axes = (int(rng.integers(2, width // 5)), int(rng.integers(2, height // 5)))
        angle = float(rng.uniform(0, 180))
        cv2.ellipse(out, centre, axes, angle, 0, 360, int(rng.integers(0, 6)), -1)
    return out


def opencv_polygons(mask: np.ndarray, epsilon_px: float) -> list[np.ndarray]:
    """Outer outlines as preannotate traces them: (N, 2) float32 x, y, corner convention."""
    out = []
    for _, contour in _regions(mask, 1):
        simple = cv2.approxPolyDP(contour, 2.0 * epsilon_px, True) if epsilon_px else contour
        out.append(((simple.reshape(-1, 2).astype(np.float32) + 0.5) / 2.0).astype(np.float32))
    return out


def _shoelace(rows_cols: np.ndarray) -> float:
    r, c = rows_cols[:, 0], rows_cols[:, 1]
    return 0.5 * abs(float(r @ np.roll(c, 1) - c @ np.roll(r, 1)))


def skimage_polygons(mask: np.ndarray, epsilon_px: float) -> list[np.ndarray]:
    """The same outlines by marching squares, simplified by Douglas-Peucker.

    Each 4-connected region's outer iso-line at 0.5 (the largest one; the others are its
    holes).
    """
    _, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    out = []
    for k in range(1, len(stats)):
        x, y, w, h = (int(v) for v in stats[k, :4])
        crop = np.pad(components[y : y + h, x : x + w] == k, 1).astype(np.float32)
        # "high": the region is traced 8-connected, which a 4-connected region also is.
        outline = max(measure.find_contours(crop, 0.5, fully_connected="high"), key=_shoelace)
        if epsilon_px:
            outline = measure.approximate_polygon(outline, epsilon_px)
        # (row, col) of pixel centres in the padded crop -> x, y at pixel corners.
        xy = np.column_stack([outline[:, 1] + x - 0.5, outline[:, 0] + y - 0.5])
        out.append(xy.astype(np.float32))
    return out


def filled_regions(mask: np.ndarray) -> list[np.ndarray]:
    """Each 4-connected region of ``mask`` with its holes filled, (H, W) bool, in label order."""
    _, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    out = []
    for k in range(1, len(stats)):
        region = (components == k).view(np.uint8)
        outer, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(region)
        cv2.drawContours(filled, outer, -1, 1, thickness=-1)
        out.append(filled.astype(bool))
    return out


def pixels_off(polygons: list[np.ndarray], regions: list[np.ndarray]) -> int:
    """Pixels where each polygon, rasterised by the readers, differs from its region."""
    height, width = regions[0].shape
    off = 0
    for points, region in zip(polygons, regions, strict=True):
        canvas = raster.blank_canvas(height, width)
        raster.paint_rle(canvas, raster.polygon_rle([points], height, width), 1)
        off += int(((canvas == 1) != region).sum())
    return off


def trace_all(
    trace: Callable[[np.ndarray, float], list[np.ndarray]], masks: list[np.ndarray], eps: float
) -> list[list[np.ndarray]]:
    return [trace(mask, eps) for mask in masks]


def bench_polygons(repeats: int, maps: int, size: tuple[int, int]) -> list[dict]:
    masks = []
    for seed in range(maps):
        classes = class_map(seed, *size)
        masks += [(classes == v).view(np.uint8) for v in np.unique(classes)]
    regions = [filled_regions(m) for m in masks]
    rows = []
    for epsilon in (0.0, 1.0):
        cv_s, cv_polys = fastest(repeats, trace_all, opencv_polygons, masks, epsilon)
        sk_s, sk_polys = fastest(repeats, trace_all, skimage_polygons, masks, epsilon)
        rows.append(
            {
                "epsilon_px": epsilon,
                "regions": sum(len(r) for r in regions),
                "opencv_ms": round(1e3 * cv_s, 2),
                "skimage_ms": round(1e3 * sk_s, 2),
                "ratio": round(sk_s / cv_s, 3),
                "vertices_opencv": sum(len(p) for ps in cv_polys for p in ps),
                "vertices_skimage": sum(len(p) for ps in sk_polys for p in ps),
                "pixels_off_opencv": sum(map(pixels_off, cv_polys, regions)),
                "pixels_off_skimage": sum(map(pixels_off, sk_polys, regions)),
            }
        )
    return rows


# -------------------------------------------------------------------------------- morphology


def min_max(
    erode: Callable, dilate: Callable, image: np.ndarray, kernel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    return erode(image, kernel), dilate(image, kernel)


def bench_morphology(repeats: int, size: tuple[int, int]) -> list[dict]:
    dense = class_map(7, *size)
    rows = []
    for margin in (2, 5):
        kernel = disc(margin)
        # The image edge is no boundary in either: cv2's default border is neutral for
        # min / max, and a reflected border (scikit-image's) repeats pixels the disc covers.
        cv_s, cv_out = fastest(repeats, min_max, cv2.erode, cv2.dilate, dense, kernel)
        sk_s, sk_out = fastest(
            repeats, min_max, morphology.erosion, morphology.dilation, dense, kernel
        )
        rank_s, rank_out = fastest(
            repeats, min_max, filters.rank.minimum, filters.rank.maximum, dense, kernel
        )
        rows.append(
            {
                "margin_px": margin,
                "image": f"{size[1]}x{size[0]}",
                "opencv_ms": round(1e3 * cv_s, 3),
                "skimage_morphology_ms": round(1e3 * sk_s, 3),
                "skimage_rank_ms": round(1e3 * rank_s, 3),
                "ratio_morphology": round(sk_s / cv_s, 1),
                "ratio_rank": round(rank_s / cv_s, 1),
                "identical_morphology": all(map(np.array_equal, cv_out, sk_out)),
                "identical_rank": all(map(np.array_equal, cv_out, rank_out)),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller inputs, fewer repeats")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats
    water = bench_water(repeats, [2000, 20000] if args.quick else [2000, 20000, 200000])
    for row in water:
        print("water", json.dumps(row))
    polygons = bench_polygons(repeats, 2 if args.quick else 6, (240, 320))
    for row in polygons:
        print("polygons", json.dumps(row))
    morph = bench_morphology(repeats, (256, 512) if args.quick else (512, 1024))
    for row in morph:
        print("morphology", json.dumps(row))
    result = {
        "name": "skimage",
        "water_ratio_skimage_vs_numpy": [r["ratio"] for r in water],
        "water_max_inliers_differ": max(r["inliers_differ"] for r in water),
        "water_max_angle_between_deg": max(r["angle_between_deg"] for r in water),
        "polygons_ratio_skimage_vs_opencv": [r["ratio"] for r in polygons],
        "polygons_pixels_off": {
            f"eps{r['epsilon_px']:g}": [r["pixels_off_opencv"], r["pixels_off_skimage"]]
            for r in polygons
        },
        "morphology_ratio_skimage_vs_opencv": [r["ratio_morphology"] for r in morph],
        "morphology_ratio_rank_vs_opencv": [r["ratio_rank"] for r in morph],
        "morphology_identical": all(r["identical_morphology"] for r in morph),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
