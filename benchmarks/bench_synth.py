"""Cost of the synthetic world's sensors against a plain numpy pass over the same rays.

One camera render and one LiDAR revolution.

    python benchmarks/bench_synth.py [--quick] [--size 320x240] [--azimuth-steps 900]

The scene is the densest vegetation preset (San Diego grassland, seed 0) seen from the trail
2 m above the ground, as `fewshot synth` renders it. Ours is :func:`fewshot_seg.synth.camera.
render` (ray casting against terrain, water and objects, shading, sensor noise) and
:func:`fewshot_seg.synth.lidar.simulate_scan` (casting, porosity, dropouts, intensity).

The reference is written here in plain numpy, independent of the caster: for every ray, the
point 10 m along it, a bilinear lookup of the world's surface height there and the gap to
it, i.e. the work of one vectorised march step over all rays at once. The ratio (ours over
the reference, same rays, same run, least CPU time of several calls each) is how many such passes
a sensor costs. Goal: at most 200 passes each. The terrain march alone may take up to 96
steps on its longest rays, and shading a pixel costs about as much again; a per-ray Python
loop, at a microsecond or more per ray and operation against tens of nanoseconds per ray for
a pass, would cost thousands.
Last line: a JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from fewshot_seg.synth.biomes import get_biome
from fewshot_seg.synth.camera import PinholeCamera, render
from fewshot_seg.synth.generate import generate_world
from fewshot_seg.synth.lidar import LidarModel, simulate_scan
from fewshot_seg.synth.world import World

#: A render and a scan may each cost this many plain passes over their rays.
GOAL_PASSES = 200


def trail_pose(world: World, x: float = 20.0, height: float = 2.0) -> np.ndarray:
    """(4, 4) pose on the trail at ``x`` looking along +x.

    OpenCV axes (z forward, y down), which for the LiDAR only turns the firing order.
    """
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    T[:3, 3] = (x, float(world.trail.centre_y(np.array([x]))[0]), height)
    return T


def plain_pass(surface: np.ndarray, world: World, origin: np.ndarray, dirs: np.ndarray) -> float:
    """One vectorised march step over (N, 3) float32 ``dirs`` from ``origin``.

    The gap between the point 10 m along each ray and the bilinear surface height under it.
    Returns the sum of the gaps (m), so that no step can be skipped.
    """
    rows, cols = surface.shape
    p = origin.astype(np.float32) + np.float32(10.0) * dirs
    gx = np.clip((p[:, 0] - world.x0) / world.res, 0, cols - 1.001)
    gy = np.clip((p[:, 1] - world.y0) / world.res, 0, rows - 1.001)
    ix, iy = gx.astype(np.int64), gy.astype(np.int64)
    fx, fy = gx - ix, gy - iy
    top = surface[iy, ix] * (1 - fx) + surface[iy, ix + 1] * fx
    bottom = surface[iy + 1, ix] * (1 - fx) + surface[iy + 1, ix + 1] * fx
    return float((p[:, 2] - (top * (1 - fy) + bottom * fy)).sum())


def best_seconds(function: Callable[[], object], repeats: int) -> float:
    """Least CPU time (s, this process's threads) of ``repeats`` calls of ``function``.

    CPU time, not wall time: on a shared machine another process preempts a 0.3 s render far
    more often than a 3 ms reference pass, which moved a wall-clock ratio by 3x between a
    quiet and a loaded run; the work each side does is what the ratio is about.
    """
    times = []
    for _ in range(repeats):
        start = time.process_time()
        function()
        times.append(time.process_time() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 repeats instead of 7")
    parser.add_argument("--size", default="320x240", help="camera WxH")
    parser.add_argument("--azimuth-steps", type=int, default=LidarModel.azimuth_steps)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    repeats = 3 if args.quick else 7
    world = generate_world(get_biome("san_diego"), seed=0)
    camera = PinholeCamera.from_fov(width, height, 90)
    lidar = LidarModel(azimuth_steps=args.azimuth_steps)
    T = trail_pose(world)
    origin, R = T[:3, 3], T[:3, :3].astype(np.float32)
    pixel_dirs = camera.rays() @ R.T
    beam_dirs = lidar.directions() @ R.T
    surface = world.surface()
    # Warm-up: the world's cached surface and slope bound, first-touch page faults.
    render(world, camera, T, rng=np.random.default_rng(0))
    simulate_scan(world, lidar, T, rng=np.random.default_rng(0))

    # Each of ours is timed between two reference timings of its own rays, so that a change
    # in the machine's load during the run moves both sides alike.
    seconds: dict[str, float] = {}
    for name, rays, ours in [
        ("render", pixel_dirs, lambda: render(world, camera, T, rng=np.random.default_rng(0))),
        ("scan", beam_dirs, lambda: simulate_scan(world, lidar, T, rng=np.random.default_rng(0))),
    ]:

        def reference(rays: np.ndarray = rays) -> float:
            return plain_pass(surface, world, origin, rays)

        before = best_seconds(reference, repeats * 5)
        seconds[name] = best_seconds(ours, repeats)
        after = best_seconds(reference, repeats * 5)
        seconds[f"{name}_reference"] = (before + after) / 2
    result: dict[str, object] = {
        "name": "synth",
        "pixels": width * height,
        "beams": len(beam_dirs),
        "render_cpu_s": round(seconds["render"], 4),
        "scan_cpu_s": round(seconds["scan"], 4),
        "reference_render_cpu_s": round(seconds["render_reference"], 5),
        "reference_scan_cpu_s": round(seconds["scan_reference"], 5),
        "ratio_render_over_reference": round(seconds["render"] / seconds["render_reference"], 1),
        "ratio_scan_over_reference": round(seconds["scan"] / seconds["scan_reference"], 1),
        "goals": {
            "ratio_render_over_reference": f"<= {GOAL_PASSES}",
            "ratio_scan_over_reference": f"<= {GOAL_PASSES}",
        },
    }
    print(
        f"render {width}x{height}: {result['render_cpu_s']} s CPU "
        f"({result['ratio_render_over_reference']} plain passes); "
        f"scan of {len(beam_dirs)} beams: {result['scan_cpu_s']} s CPU "
        f"({result['ratio_scan_over_reference']} plain passes)"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
