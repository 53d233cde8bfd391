"""The map folder's files from the fused voxels: the voxel table, the point cloud, the top view.

Written into the map's temporary folder by :func:`fewshot_seg.mapping.build_map.build_map`
after the last scan and the stereo water plane (formats: :mod:`fewshot_seg.formats.map_folder`,
:mod:`fewshot_seg.formats.top_view`, :mod:`fewshot_seg.formats.rerun_recording`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats import map_folder, top_view
from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.hashing import unpack_keys


def write_map_files(
    folder: Path,
    state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    *,
    fusion_method: str,
    voxel_size: float,
    ontology: Ontology,
    track: np.ndarray,
    rerun: str | os.PathLike[str] | None = None,
) -> tuple[int, int]:
    """``voxels.parquet``, ``map.ply`` and ``bev.png`` (and the Rerun recording) in ``folder``.

    Args:
        folder: the map's (temporary) folder.
        state: the fused voxels: (V,) keys, hits, ranges and the rule's class state.
        fusion_method: the rule that fused them (``fusion.FUSION_METHODS``).
        voxel_size: voxel edge (m).
        ontology: the map's classes.
        track: (T, 3) vehicle positions (m), drawn on the top view.
        rerun: also a Rerun recording there (None: none).

    Returns:
        (voxels, voxels with a class).
    """
    keys, hits, ranges, conf = state
    probs, cls, confidence, metres = fusion.finalize(
        fusion_method, ranges, conf, num_classes=len(ontology)
    )
    index = unpack_keys(keys)
    table = map_folder.voxel_table(
        index,
        hits=hits,
        ranges=metres,
        cls=cls,
        confidence=confidence,
        probs=probs,
        voxel_size=voxel_size,
        ontology=ontology,
    )
    map_folder.write_parquet(table, folder / "voxels.parquet")
    centres = (index + 0.5) * voxel_size
    map_folder.write_ply(folder / "map.ply", centres, cls, ontology=ontology)
    top_view.write_bev(
        folder / "bev.png", index, cls, ontology=ontology, voxel_size=voxel_size, track=track
    )
    if rerun is not None:
        from fewshot_seg.formats.rerun_recording import write_rerun  # rerun-sdk is optional

        write_rerun(rerun, centres, cls, ontology=ontology, voxel_size=voxel_size)
    return len(keys), int((cls >= 0).sum())
