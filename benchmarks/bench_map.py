"""Benchmark.

The whole `fewshot map` loop on a generated log shaped like the paper's vehicle: 3 LiDARs of 60k
points at 10 Hz and 3 cameras with precomputed semantics.

Reports the real-time factor (seconds of log per second of wall time, reading files,
interpolating poses, projecting into every camera, fusing, flushing and writing the map
folder all included) and the map's memory per voxel (allocated bytes of the voxel arrays and
hash table at the map's largest, divided by its voxels). The reference is the log's own
duration, i.e. real time.

    python benchmarks/bench_map.py [--quick] [--seconds 5]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

# The test world and toy datasets are test support (tests/support/), not part of the wheel;
# a benchmark run as a script finds them from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from fewshot_seg.mapping.build_map import MapOptions, build_map
from tests.support.world import write_synthetic_log


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one second of log")
    parser.add_argument("--seconds", type=float, default=5.0, help="log length (s)")
    parser.add_argument("--image-size", default="480x300", help="semantics WxH per camera")
    args = parser.parse_args()
    seconds = 1.0 if args.quick else args.seconds
    width, height = (int(v) for v in args.image_size.split("x"))
    with tempfile.TemporaryDirectory(prefix="bench_map_") as tmp:
        t = time.perf_counter()
        log = write_synthetic_log(
            Path(tmp) / "log",
            scans=int(round(seconds * 10)),
            lidars=("top", "left", "right"),
            cameras=("front", "left", "right"),
            image_size=(width, height),
            lidar_shape=(1875, 32),  # 60,000 beams per scan ...
            lidar_elevation=(-25.0, -3.0),  # ... all of which return (none into the sky)
            images=False,
            speed=3.0,
        )
        generate_s = time.perf_counter() - t
        # A small warm-up map compiles / loads the numba kernels, as any second run would.
        warm = write_synthetic_log(Path(tmp) / "warm", scans=1, images=False)
        build_map(warm, Path(tmp) / "warm_map")
        summary = build_map(log, Path(tmp) / "map", MapOptions())
    per_voxel = summary.peak_map_bytes / max(summary.peak_map_voxels, 1)
    result = {
        "name": "map",
        "log_seconds": round(summary.log_duration_s, 2),
        "scans": summary.scans_fused,
        "points": summary.points_fused,
        "camera_frames": summary.camera_frames,
        "voxels": summary.voxels,
        "wall_s": round(summary.wall_s, 3),
        "real_time_factor": round(summary.real_time_factor, 2),
        "points_per_s": round(summary.points_fused / summary.wall_s),
        "bytes_per_voxel": round(per_voxel, 1),
        "peak_map_mib": round(summary.peak_map_bytes / 2**20, 1),
        "generate_s": round(generate_s, 1),
        "goals": {"real_time_factor": ">= 10", "bytes_per_voxel": "<= 24"},
    }
    print(
        f"map: {result['log_seconds']} s of log in {result['wall_s']} s: "
        f"{result['real_time_factor']}x real time (goal >= 10), "
        f"{result['bytes_per_voxel']} B/voxel (goal <= 24)"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
