"""The semantic voxel map folder's data files (``docs/formats.md``, "The semantic voxel map").

``voxels.parquet`` (ix, iy, iz int32; x, y, z float32 voxel centres; hits uint32; range
float32, NaN without semantics; class int16, -1 without semantics; confidence float32 and,
for the rules that keep every class's confidence, conf_<class> float32) and ``map.ply``
(binary little-endian voxel centres coloured by class, with a ``class`` property;
CloudCompare and Open3D read it). The folder's pictures are drawn by
:mod:`fewshot_seg.formats.top_view` (``bev.png``), its Rerun recording by
:mod:`fewshot_seg.formats.rerun_recording`. Every file is written through a temporary
sibling and renamed.

Versions (``format`` in ``map.yaml``; absent = 1). Version 1 had no ``confidence`` column and
``conf_<class>`` columns for every rule; version 2 (the compact voxel layout) has
``confidence`` always and ``conf_<class>`` only for ``bayes``, ``vote`` and ``average``: the
range rule keeps the class and its confidence, not the other classes'. :func:`read_voxels`
reads both and gives every table a ``confidence`` column.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from fewshot_seg.core.atomic import atomic_path, atomic_write_bytes
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology

if TYPE_CHECKING:  # pandas is imported where it is used
    import pandas as pd

UNSEEN_COLOUR = np.array([128, 128, 128], dtype=np.uint8)  # voxels without semantics
#: The map folder version ``fewshot map`` writes (module docstring).
FORMAT_VERSION = 2


def voxel_table(
    index: np.ndarray,
    *,
    hits: np.ndarray,
    ranges: np.ndarray,
    cls: np.ndarray,
    confidence: np.ndarray,
    probs: np.ndarray | None,
    voxel_size: float,
    ontology: Ontology,
) -> pa.Table:
    """The ``voxels.parquet`` table (version :data:`FORMAT_VERSION`).

    Args:
        index: (V, 3) int voxel indices (ix, iy, iz).
        hits: (V,) uint32 points per voxel.
        ranges: (V,) float32 range (m) of the measurement behind the class (NaN without
            semantics).
        cls: (V,) int16 class (-1 without semantics).
        confidence: (V,) float32 confidence of ``cls`` (NaN without semantics).
        probs: (V, C) float32 confidences of every class (NaN without semantics), or None
            for a rule that keeps the class's only (no ``conf_<class>`` columns).
        voxel_size: voxel edge (m).
        ontology: names the ``conf_<class>`` columns.
    """
    index = np.asarray(index, dtype=np.int64)
    centres = ((index + 0.5) * voxel_size).astype(np.float32)
    columns: dict[str, np.ndarray] = {
        "ix": index[:, 0].astype(np.int32),
        "iy": index[:, 1].astype(np.int32),
        "iz": index[:, 2].astype(np.int32),
        "x": centres[:, 0],
        "y": centres[:, 1],
        "z": centres[:, 2],
        "hits": np.asarray(hits, dtype=np.uint32),
        "range": np.asarray(ranges, dtype=np.float32),
        "class": np.asarray(cls, dtype=np.int16),
        "confidence": np.asarray(confidence, dtype=np.float32),
    }
    if probs is not None:
        for c, name in enumerate(ontology.classes):
            columns[f"conf_{name}"] = np.ascontiguousarray(probs[:, c], dtype=np.float32)
    return pa.table(columns)


def read_voxels(folder: str | os.PathLike[str], columns: list[str] | None = None) -> pd.DataFrame:
    """``voxels.parquet`` of a map folder of any version, with a ``confidence`` column.

    Args:
        folder: the map folder.
        columns: the columns to read (None: all); ``confidence`` may be asked of a version-1
            folder, where it is the largest ``conf_<class>`` (NaN without semantics).

    Raises:
        FewshotError: no such file, or not a readable voxel table.
    """
    import pandas as pd

    path = Path(folder) / "voxels.parquet"
    if not path.is_file():
        raise FewshotError(path, "no such file (not a map folder from fewshot map)")
    try:
        names = pq.read_schema(path).names
        derive = "confidence" not in names and (columns is None or "confidence" in columns)
        wanted = None
        if columns is not None:
            extra = [n for n in names if n.startswith("conf_")] if derive else []
            wanted = [c for c in columns if c != "confidence" or not derive] + extra
        table = pd.read_parquet(path, columns=wanted)
    except FewshotError:
        raise
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise FewshotError(path, f"not a readable voxel table: {exc}") from None
    if derive:
        conf = np.nan_to_num(table.filter(like="conf_").to_numpy(np.float32), nan=-np.inf)
        best = conf.max(axis=1) if conf.shape[1] else np.full(len(table), np.nan, np.float32)
        table["confidence"] = np.where(table["class"].to_numpy() >= 0, best, np.nan).astype(
            np.float32
        )
        if columns is not None:
            table = table[columns]
    return table


def write_parquet(table: pa.Table, path: str | os.PathLike[str]) -> None:
    """Write a Parquet file atomically (zstd)."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def class_colours(cls: np.ndarray, ontology: Ontology) -> np.ndarray:
    """(V, 3) uint8 display colour per voxel class; grey for -1 (no semantics)."""
    lut = np.vstack([ontology.colors, UNSEEN_COLOUR[None]])
    return lut[np.where(cls >= 0, cls, len(ontology.colors))]


# One vertex of map.ply: the voxel centre, its class colour and its class index.
_PLY_VERTEX = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("class", "<i2"),
    ]
)


def write_ply(
    path: str | os.PathLike[str], centres: np.ndarray, cls: np.ndarray, *, ontology: Ontology
) -> None:
    """Binary little-endian PLY of voxel centres.

    Properties: x y z float, red green blue uchar, class short (-1 = no semantics).
    """
    centres = np.asarray(centres, dtype=np.float32)
    colours = class_colours(cls, ontology)
    vertex = np.empty(len(centres), dtype=_PLY_VERTEX)
    vertex["x"], vertex["y"], vertex["z"] = centres.T
    vertex["red"], vertex["green"], vertex["blue"] = colours.T
    vertex["class"] = cls
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment fewshot-seg semantic voxel map, ontology {ontology.name}, "
        f"classes {' '.join(ontology.classes)}\n"
        f"element vertex {len(vertex)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "property short class\nend_header\n"
    )
    atomic_write_bytes(path, header.encode("ascii") + vertex.tobytes())


def read_ply_vertices(path: str | os.PathLike[str]) -> np.ndarray:
    """Read back a PLY written by :func:`write_ply` (structured array of vertices)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return np.frombuffer(data[end:], dtype=_PLY_VERTEX)
