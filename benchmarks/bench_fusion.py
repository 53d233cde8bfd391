"""Benchmark.

Range-based fusion of 100k-point LiDAR frames into a voxel map that already holds over 1M
voxels, as a ratio to Open3D's ``voxel_down_sample`` of the same points in the same run.

``voxel_down_sample`` is the cheapest thing a mapping stack does with a frame (hash every
point to its voxel and average); fusion does that and also looks each voxel up in the 1M-voxel
map, inserts new ones and applies the range rule to the class confidences. Ratio < 1 means
fusing costs less than Open3D's down-sampling. Goals: ratio <= 0.5 and >= 5 M points/s. The
Open3D time excludes building its PointCloud (the conversion from numpy), which favours the
reference.

    python benchmarks/bench_fusion.py [--quick]

The last printed line is a JSON object: points_per_s and ratio_vs_open3d (null when Open3D
is not installed: ``pip install open3d``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from fewshot_seg.mapping.voxel_map import VoxelMap

VOXEL = 0.2
C = 6


def lidar_frame(rng: np.random.Generator, origin: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) float64 points: 70 % ground within 60 m, 30 % trees / obstacles up to 4 m."""
    ground = int(n * 0.7)
    r = 60 * np.sqrt(rng.random(n))
    a = rng.uniform(0, 2 * np.pi, n)
    points = np.stack(
        [origin[0] + r * np.cos(a), origin[1] + r * np.sin(a), rng.normal(0, 0.05, n)], axis=1
    )
    points[ground:, 2] = rng.uniform(0, 4, n - ground)
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    parser.add_argument("--points", type=int, default=100_000)
    args = parser.parse_args()
    frames = 5 if args.quick else 30
    rng = np.random.default_rng(0)

    vmap = VoxelMap(VOXEL, C, "range")
    # Pre-fill: a 220 m x 220 m ground patch (about 1.2M voxels).
    g = np.arange(-110, 110, VOXEL) + VOXEL / 2
    gx, gy = np.meshgrid(g, g)
    fill = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.05)], axis=1)
    vmap.integrate(fill, np.zeros(3))
    prefilled = len(vmap)
    assert prefilled >= 1_000_000

    batches = []
    for k in range(frames + 1):
        origin = np.array([k * 1.0, 0.0, 1.8])
        points = lidar_frame(rng, origin, args.points)
        probs = rng.dirichlet(np.ones(C), args.points).astype(np.float32)
        probs[rng.random(args.points) < 0.3] = np.nan  # outside every camera
        batches.append((points, origin, probs))
    vmap.integrate(*batches[0])  # compiles the kernel (numba caches it on disk)

    try:
        import open3d as o3d
    except ImportError:
        o3d = None
    ours, reference = [], []
    for points, origin, probs in batches[1:]:
        t = time.perf_counter()
        vmap.integrate(points, origin, probs)
        ours.append(time.perf_counter() - t)
        if o3d is not None:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            t = time.perf_counter()
            cloud.voxel_down_sample(VOXEL)
            reference.append(time.perf_counter() - t)
    per_frame = statistics.median(ours)
    result = {
        "name": "fusion",
        "frames": frames,
        "points_per_frame": args.points,
        "map_voxels_before": prefilled,
        "map_voxels_after": len(vmap),
        "bytes_per_voxel": round(vmap.nbytes / len(vmap), 1),
        "fusion_ms_per_frame": round(per_frame * 1e3, 2),
        "fusion_ms_best_frame": round(min(ours) * 1e3, 2),
        "points_per_s": round(args.points / per_frame),
        "open3d_ms_per_frame": round(statistics.median(reference) * 1e3, 2) if reference else None,
        "ratio_vs_open3d": round(per_frame / statistics.median(reference), 3)
        if reference
        else None,
        "reference": "open3d.geometry.PointCloud.voxel_down_sample"
        if reference
        else "missing: open3d not installed",
        "goals": {"points_per_s": ">= 5e6", "ratio_vs_open3d": "<= 0.5"},
    }
    print(
        f"fusion {result['fusion_ms_per_frame']} ms/frame = "
        f"{result['points_per_s'] / 1e6:.2f} M points/s (goal >= 5), open3d "
        f"{result['open3d_ms_per_frame']} ms/frame: ratio {result['ratio_vs_open3d']} "
        "(goal <= 0.5)"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
