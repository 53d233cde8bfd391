"""The voxels of a map as arrays: look-ups by index and a map rebuilt.

What both map scores use (``map-eval``'s synthetic truth voxels, :mod:`map_eval`, and its
labelled LiDAR scans, :mod:`map_eval_lidar`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fewshot_seg.formats import map_folder
from fewshot_seg.mapping.hashing import pack_keys

if TYPE_CHECKING:
    from fewshot_seg.evaluate.refine import GuidedRefinement
    from fewshot_seg.mapping.voxel_map import VoxelMap


def classes_at(map_index: np.ndarray, map_class: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Class of each query voxel in a map given as arrays.

    Args:
        map_index: (V, 3) int voxel indices of the map.
        map_class: (V,) int class of each map voxel.
        query: (Q, 3) int voxel indices.

    Returns:
        (Q,) int16 class, -1 where the map has no such voxel.
    """
    keys = pack_keys(map_index)
    order = np.argsort(keys)
    sorted_keys = keys[order]
    q = pack_keys(query)
    pos = np.clip(np.searchsorted(sorted_keys, q), 0, max(len(keys) - 1, 0))
    found = (sorted_keys[pos] == q) if len(keys) else np.zeros(len(q), bool)
    out = np.full(len(q), -1, dtype=np.int16)
    out[found] = np.asarray(map_class)[order][pos[found]]
    return out


def recorded_refinement(meta: dict[str, Any]) -> GuidedRefinement | None:
    """The guided filter a map's probabilities went through (``map.yaml`` ``refine``).

    None for a map of the model's own probabilities, or one written before the key existed;
    map-eval validates the record (``MapYamlSettings``) before it is read here.
    """
    from fewshot_seg.evaluate.refine import GuidedRefinement

    record = meta.get("refine")
    return GuidedRefinement(**record) if record else None


def rebuild_map(
    log: Path,
    meta: dict[str, Any],
    *,
    method: str,
    observer: Callable[[int, int, VoxelMap], None] | None = None,
) -> pd.DataFrame:
    """Rebuild the map of ``log`` with the settings of its ``map.yaml`` but another fusion.

    The settings include the model's checkpoint, size and refinement, so the rebuilt map's
    classes are those the map was made with.

    ``meta`` is the ``map.yaml``, ``method`` the fusion rule; returns the voxels
    (``ix, iy, iz, class``).

    ``observer`` is passed to :func:`~fewshot_seg.mapping.build_map.build_map` (called after each
    scan with the map so far).
    """
    from fewshot_seg.mapping.build_map import MapOptions, build_map

    semantics = meta.get("semantics")
    checkpoint = None if semantics in (None, "semantics/") else Path(str(semantics))
    scale = meta.get("scale")  # the model's input size, as the map was made (map --scale)
    options = MapOptions(
        voxel_size=float(meta["voxel_size"]),
        fusion=method,
        window=0.0,  # keep every voxel in memory so the observer can see all of them
        max_dt=float(meta.get("max_dt", 0.05)),
        checkpoint=checkpoint,
        scale=(int(scale[0]), int(scale[1])) if checkpoint is not None and scale else None,
        refine=recorded_refinement(meta) if checkpoint is not None else None,
        semantic_range=(
            float(meta["semantic_range"]) if meta.get("semantic_range") is not None else None
        ),
        occlusion=bool(meta.get("occlusion", False)),
        surface_height=(
            float(meta["surface_height"]) if meta.get("surface_height") is not None else None
        ),
    )
    with tempfile.TemporaryDirectory(prefix="fewshot-map-eval-") as tmp:
        out = Path(tmp) / "map"
        build_map(log, out, options, observer=observer)
        return map_folder.read_voxels(out, columns=["ix", "iy", "iz", "class"])
