"""The ontologies' classes and the remap tables of docs/formats.md, written out by hand.

The tests' own copy of "Ontologies and remaps" (not read from configs/): the remap tests
check the package's YAML against it, and the real-data tests recount labels with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

OFFROAD6 = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]
OURS10 = [
    "ground", "trail", "grass", "dry_vegetation", "lush_vegetation",
    "trunk", "log", "obstacle", "water", "sky",
]  # fmt: skip
G, GR, V, OB, W, S, X = 0, 1, 2, 3, 4, 5, 255
# docs/formats.md's remap table, column by column: raw value -> offroad6 index (X = ignore).
YAMAHA_TABLE = {0: X, 1: G, 2: GR, 3: G, 4: W, 5: OB, 6: GR, 7: V, 8: S}
RELLIS_TABLE = {
    10: G, 33: G, 23: G, 3: GR, 4: V, 19: V,
    15: OB, 9: OB, 8: OB, 5: OB, 27: OB, 34: OB, 18: OB, 17: OB, 12: OB,
    6: W, 31: W, 7: S, 0: X, 1: X, 29: X, 30: X, 32: X,
}  # fmt: skip
# 255 (unlabelled) stays unlabelled in the project's own ontology.
OURS10_TABLE = {0: G, 1: G, 2: GR, 3: V, 4: V, 5: V, 6: OB, 7: OB, 8: W, 9: S, 255: X}
# Point labels (docs/mapping.md, "Shipped LiDAR configs"): SemanticKITTI's 34 raw ids, 255
# moving-motorcyclist an obstacle, 0 unlabeled unlabelled by the ontology's unlabelled_id.
SEMANTIC_KITTI_TABLE = {
    0: X, 1: X, 40: G, 44: G, 48: G, 49: G, 60: G, 72: GR, 70: V, 71: V,
    **dict.fromkeys([10, 11, 13, 15, 16, 18, 20, 30, 31, 32, 50, 51, 52, 80, 81, 99], OB),
    **dict.fromkeys(range(252, 260), OB),
}  # fmt: skip
# RELLIS-3D's 20 LiDAR ids: the image table's choices; 0 void unlabelled by the ontology.
RELLIS_LIDAR_TABLE = {k: v for k, v in RELLIS_TABLE.items() if k not in (29, 30, 32)}
# The release's LiDAR learning map (benchmarks/SalsaNext/.../labels/rellis.yaml), as
# learning ids: raw -> learning id, 0 ignored.
RELLIS_LIDAR_LEARNING = {
    0: 0, 1: 0, 3: 1, 4: 2, 5: 3, 6: 4, 7: 0, 8: 5, 9: 0, 10: 0,
    12: 0, 15: 6, 17: 7, 18: 8, 19: 9, 23: 10, 27: 11, 31: 12, 33: 13, 34: 14,
}  # fmt: skip


def table_lut(table: dict[int, int]) -> np.ndarray:
    lut = np.full(256, -1, dtype=np.int16)
    for raw, value in table.items():
        lut[raw] = value
    return lut


YAMAHA_LUT = table_lut(YAMAHA_TABLE)
RELLIS_LUT = table_lut(RELLIS_TABLE)


def palette_indices(path: Path) -> np.ndarray:
    im = Image.open(path)
    assert im.mode == "P"
    return np.asarray(im)
