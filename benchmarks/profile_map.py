"""Where `fewshot map`'s time goes on bench_map's log, stage by stage (cProfile).

Not a benchmark (``make bench`` does not run it): the table of docs/mapping.md
("Implementation notes", the profile) comes from it. The stages are the cumulative times of
the functions that do them; ``other`` is the rest of the wall time (the loop, the summary).
The scans are prepared in the loop itself (``build_map.LOOKAHEAD = 0``), so the wall time is
that of one thread: `fewshot map` prepares the next scans in a worker thread.

    python benchmarks/profile_map.py [--seconds 2] [--log DIR]

The last printed line is a JSON object of seconds per stage.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fewshot_seg.mapping import build_map as build_map_module  # noqa: E402
from fewshot_seg.mapping.build_map import MapOptions, build_map  # noqa: E402
from tests.support.world import write_synthetic_log  # noqa: E402

#: stage -> (file suffix, function name) whose cumulative time it is.
STAGES = {
    "read scans": ("formats/logs/folder.py", "read_scan"),
    "poses": ("core/geometry.py", "at"),
    "to world": ("core/geometry.py", "scan_to_world"),
    "semantics (read)": ("mapping/semantics.py", "get"),
    "projection": ("mapping/projection.py", "probabilities"),
    "class restriction": ("mapping/class_roles.py", "keep_map_classes"),
    "fusion": ("mapping/voxel_map.py", "integrate"),
    "flush": ("mapping/voxel_map.py", "pop_far"),
    "write tiles": ("mapping/tiles.py", "write"),
    "merge": ("mapping/tiles.py", "merge"),
    "write map": ("mapping/build_map.py", "_write_map_files"),
    "stereo water": ("mapping/build_map.py", "_fuse_stereo_water"),
}


def bench_log(dst: Path, seconds: float) -> Path:
    """bench_map's log: 3 LiDARs of 60k points at 10 Hz, 3 cameras of 480x300 semantics."""
    return write_synthetic_log(
        dst,
        scans=int(round(seconds * 10)),
        lidars=("top", "left", "right"),
        cameras=("front", "left", "right"),
        image_size=(480, 300),
        lidar_shape=(1875, 32),
        lidar_elevation=(-25.0, -3.0),
        images=False,
        speed=3.0,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="log length (s)")
    parser.add_argument("--log", type=Path, help="an existing log (default: generate one)")
    args = parser.parse_args()
    # cProfile follows one thread: the scans are prepared in the loop, not ahead in a worker.
    build_map_module.LOOKAHEAD = 0
    with tempfile.TemporaryDirectory(prefix="profile_map_") as tmp:
        log = args.log or bench_log(Path(tmp) / "log", args.seconds)
        warm = write_synthetic_log(Path(tmp) / "warm", scans=1, images=False)
        build_map(warm, Path(tmp) / "warm_map")
        build_map(log, Path(tmp) / "warm_again")  # numba's cache loaded for every kernel
        profile = cProfile.Profile()
        profile.enable()
        summary = build_map(log, Path(tmp) / "map", MapOptions())
        profile.disable()
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    seconds = {}
    for stage, (suffix, name) in STAGES.items():
        seconds[stage] = sum(
            cumulative
            for (path, _, function), (_, _, _, cumulative, _) in stats.items()
            if function == name and path.replace("\\", "/").endswith(suffix)
        )
    # The projection's time includes reading the semantics frames it asks for.
    seconds["projection"] -= seconds["semantics (read)"]
    seconds["other"] = summary.wall_s - sum(seconds.values())
    print(f"{summary.log_duration_s:.1f} s of log in {summary.wall_s:.2f} s (profiled)")
    for stage, value in seconds.items():
        print(f"  {stage:18s} {value:7.3f} s  {100 * value / summary.wall_s:5.1f} %")
    print(json.dumps({k: round(v, 3) for k, v in seconds.items()} | {"wall_s": summary.wall_s}))


if __name__ == "__main__":
    main()
