"""Benchmark.

The whole `fewshot map` loop on a generated log shaped like the paper's vehicle: 3 LiDARs of 60k
points at 10 Hz and 3 cameras with precomputed semantics.

Reports the real-time factor (seconds of log per second of wall time, reading files,
interpolating poses, projecting into every camera, fusing, flushing and writing the map
folder all included) and the map's memory per voxel (allocated bytes of the voxel table at
the map's largest, divided by its voxels). The reference is the log's own duration, i.e. real
time. Goals: >= 10x real time, <= 24 bytes per voxel. The same log is mapped again without
the surface rule (docs/mapping.md, "Surface classes"), and the ratio of the two wall times is
printed (not for logs over a minute: the long-drive run measures memory).

Long drives (``--seconds 600 --light --yaw-rate 0``: 10 minutes straight on, 1.8 km, with a
lighter log that this machine generates in minutes): the process's resident memory is sampled
after every scan, and the peak of each minute of log is printed with the voxels the map
keeps in memory; the goal is a peak flat within 10 % from minute 2 to the last (the voxels
beyond ``--window`` flushed to tiles). The final merge of the tiles is reported apart.

    python benchmarks/bench_map.py [--quick] [--seconds 5] [--light] [--yaw-rate 0.1]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

# The test world and toy datasets are test support (tests/support/), not part of the wheel;
# a benchmark run as a script finds them from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


from fewshot_seg.mapping.build_map import MapOptions, build_map
from fewshot_seg.mapping.voxel_map import VoxelMap
from tests.support.world import write_synthetic_log


def rss_bytes() -> int:
    """The process's resident memory now (bytes; Linux /proc, else the peak so far)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class MemoryTrace:
    """Peak RSS and voxels in memory per minute of log (a ``build_map`` observer)."""

    def __init__(self) -> None:
        self.first: int | None = None
        self.minutes: dict[int, tuple[int, int]] = {}  # minute -> (peak RSS, voxels then)

    def __call__(self, scan: int, stamp: int, vmap: VoxelMap) -> None:
        self.first = stamp if self.first is None else self.first
        minute = int((stamp - self.first) // 60_000_000_000)
        rss = rss_bytes()
        if rss > self.minutes.get(minute, (0, 0))[0]:
            self.minutes[minute] = (rss, len(vmap))

    def flatness(self) -> float | None:
        """Largest over smallest per-minute peak from minute 2 on (None under 3 minutes)."""
        peaks = [rss for minute, (rss, _) in self.minutes.items() if minute >= 1]
        return max(peaks) / min(peaks) if len(peaks) >= 2 else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one second of log")
    parser.add_argument("--seconds", type=float, default=5.0, help="log length (s)")
    parser.add_argument("--image-size", default="480x300", help="semantics WxH per camera")
    parser.add_argument(
        "--light", action="store_true", help="3 LiDARs of 9,600 points, 96x60 semantics"
    )
    parser.add_argument("--yaw-rate", type=float, default=0.1, help="rad/s (0: straight on)")
    args = parser.parse_args()
    seconds = 1.0 if args.quick else args.seconds
    width, height = (int(v) for v in args.image_size.split("x"))
    if args.light:
        width, height = 96, 60
    trace = MemoryTrace()
    with tempfile.TemporaryDirectory(prefix="bench_map_") as tmp:
        t = time.perf_counter()
        log = write_synthetic_log(
            Path(tmp) / "log",
            scans=int(round(seconds * 10)),
            lidars=("top", "left", "right"),
            cameras=("front", "left", "right"),
            image_size=(width, height),
            lidar_shape=(600, 16) if args.light else (1875, 32),  # 60,000 beams per scan ...
            lidar_elevation=(-25.0, -3.0),  # ... all of which return (none into the sky)
            images=False,
            speed=3.0,
            yaw_rate=args.yaw_rate,
        )
        generate_s = time.perf_counter() - t
        # A small warm-up map compiles / loads the numba kernels, as any second run would.
        warm = write_synthetic_log(Path(tmp) / "warm", scans=1, images=False)
        build_map(warm, Path(tmp) / "warm_map")
        summary = build_map(log, Path(tmp) / "map", MapOptions(), observer=trace)
        peak_rss = rss_bytes()
        # The same log without the surface rule (docs/mapping.md, "Surface classes"): what
        # the terrain and the rule cost, as a ratio in this run.
        plain = (
            build_map(  # with an observer as the first map has: the same per-scan work
                log, Path(tmp) / "plain", MapOptions(surface_height=None), observer=MemoryTrace()
            )
            if seconds <= 60
            else None
        )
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
        "tiles": summary.tiles,
        "rss_mib_per_minute": {
            m: round(rss / 2**20, 1) for m, (rss, _) in sorted(trace.minutes.items())
        },
        "voxels_in_memory_per_minute": {m: v for m, (_, v) in sorted(trace.minutes.items())},
        "rss_flatness_from_minute_2": None
        if trace.flatness() is None
        else round(trace.flatness(), 3),  # type: ignore[arg-type]
        "rss_mib_after_merge": round(peak_rss / 2**20, 1),
        "surface_rule_wall_ratio": None
        if plain is None
        else round(summary.wall_s / plain.wall_s, 3),
        "goals": {
            "real_time_factor": ">= 10",
            "bytes_per_voxel": "<= 24",
            "rss_flatness_from_minute_2": "<= 1.10",
        },
    }
    print(
        f"map: {result['log_seconds']} s of log in {result['wall_s']} s: "
        f"{result['real_time_factor']}x real time (goal >= 10), "
        f"{result['bytes_per_voxel']} B/voxel (goal <= 24)"
    )
    if plain is not None:
        print(
            f"  the surface rule: {result['surface_rule_wall_ratio']}x the time without it "
            f"({plain.wall_s:.2f} s)"
        )
    for minute, (rss, voxels) in sorted(trace.minutes.items()):
        print(f"  minute {minute + 1}: peak RSS {rss / 2**20:.0f} MiB, {voxels} voxels in memory")
    if trace.flatness() is not None:
        print(f"  peak RSS from minute 2 on: max / min {trace.flatness():.3f} (goal <= 1.10)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
