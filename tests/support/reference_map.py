"""The small log behind ``tests/fixtures/map_v1``: a map made before the compact voxel layout.

``tests/fixtures/map_v1/`` holds ``voxels.parquet`` and ``map.yaml`` of ``fewshot map`` on
:func:`reference_log` with the default options and with ``--window 4`` (tiles flushed), made
by the code of the map folder's version 1 (float32 ranges, every class's confidence as
uint16). A test maps the same log with today's code and compares voxel for voxel; the same
files are the old-version folder that the reader must still read.

    PYTHONPATH=. python tests/support/reference_map.py  # rewrites it (version-1 code only)
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.support.world import write_synthetic_log  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "map_v1"
#: (fixture sub-folder, `fewshot map` window in m).
VARIANTS = (("default", 100.0), ("window4", 4.0))


def reference_log(dst: Path) -> Path:
    """Three LiDARs, three cameras and stereo (as bench_map's vehicle, smaller), 8 scans."""
    return write_synthetic_log(
        dst,
        scans=8,
        lidars=("top", "left", "right"),
        cameras=("front", "left", "right"),
        lidar_shape=(360, 16),
        stereo=True,
        images=False,
        speed=3.0,
    )


def main() -> None:
    """Write the fixture from the code checked out now."""
    import shutil

    from fewshot_seg.mapping.build_map import MapOptions, build_map

    with tempfile.TemporaryDirectory() as tmp:
        log = reference_log(Path(tmp) / "log")
        for name, window in VARIANTS:
            out = Path(tmp) / name
            build_map(log, out, MapOptions(window=window))
            (FIXTURE / name).mkdir(parents=True, exist_ok=True)
            for file in ("voxels.parquet", "map.yaml"):
                shutil.copy(out / file, FIXTURE / name / file)


if __name__ == "__main__":
    main()
