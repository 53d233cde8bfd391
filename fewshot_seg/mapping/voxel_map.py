"""The sparse hashed semantic voxel map (``docs/formats.md``, "The semantic voxel map").

Voxel (ix, iy, iz) = floor(world / voxel_size). Each voxel holds its hit count, the range of
the measurement its confidences came from and the fusion rule's class state (see
``fusion``). Storage is a set of parallel numpy arrays (rows in insertion order) plus an
int32 open-addressing hash table from voxel key to row (``hashing``). Per voxel, for the
paper's range fusion with C classes: key 8 + hits 4 + range 4 + 2C bytes (28 for C = 6), plus
at most 12.5 % slack from growth and 5.3-8 bytes of hash table (load 0.5-0.75).

Long drives stay in bounded memory: :meth:`VoxelMap.pop_far` removes voxels farther than a
window from the vehicle and returns them as a :class:`VoxelState`, which the caller writes to
a Parquet tile and merges back at the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.core.parallel import compiled_call
from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.hashing import (
    far_mask,
    lookup_rows,
    pack_keys,
    rebuild_table,
    unpack_keys,
)

_GROWTH = 1.125  # array growth factor: little slack per voxel, amortised O(1) appends
_MAX_LOAD = 0.75  # hash table load that triggers a rebuild ...
_REBUILD_LOAD = 0.5  # ... at this load


@dataclass
class VoxelState:
    """Raw per-voxel state of some voxels (rows aligned).

    Attributes:
        keys: (V,) int64 packed voxel keys (``hashing.pack_keys``).
        hits: (V,) uint32 LiDAR / stereo points that fell in the voxel.
        range: (V,) float32 range (m) of the measurement behind the confidences; inf = none.
        conf: (V, C) the fusion rule's class state (``fusion.conf_dtype``).
        count: (V,) uint32 semantic measurements (``average`` only, else None).
    """

    keys: np.ndarray
    hits: np.ndarray
    range: np.ndarray
    conf: np.ndarray
    count: np.ndarray | None

    def __len__(self) -> int:
        return len(self.keys)


class VoxelMap:
    """A growable sparse voxel map fused with one rule.

    Args:
        voxel_size: voxel edge (m).
        num_classes: C, the ontology's class count.
        method: fusion rule, one of ``fusion.FUSION_METHODS``.
        capacity: initial number of rows.
    """

    def __init__(
        self, voxel_size: float, num_classes: int, method: str = "range", capacity: int = 1 << 16
    ) -> None:
        if not voxel_size > 0:
            raise ValueError("voxel_size must be positive")
        self.voxel_size = float(voxel_size)
        self.num_classes = int(num_classes)
        self.method = method
        self._code = fusion.method_code(method)
        self.n = 0
        self.rejected = 0
        self._allocate(max(int(capacity), 16))
        self._table = np.full(max(int(capacity / _REBUILD_LOAD), 32), -1, dtype=np.int32)

    # storage -----------------------------------------------------------------------------
    def _fresh(self, capacity: int):
        keys = np.empty(capacity, dtype=np.int64)
        hits = np.zeros(capacity, dtype=np.uint32)
        ranges = np.full(capacity, np.inf, dtype=np.float32)
        conf = np.zeros((capacity, self.num_classes), dtype=fusion.conf_dtype(self.method))
        count = np.zeros(capacity if self.method == "average" else 0, dtype=np.uint32)
        return keys, hits, ranges, conf, count

    def _allocate(self, capacity: int) -> None:
        self._keys, self._hits, self._ranges, self._conf, self._count = self._fresh(capacity)

    def _grow(self, capacity: int) -> None:
        arrays = self._fresh(capacity)
        n = self.n
        for new, old in zip(
            arrays, (self._keys, self._hits, self._ranges, self._conf, self._count), strict=True
        ):
            if len(old):
                new[:n] = old[:n]
        self._keys, self._hits, self._ranges, self._conf, self._count = arrays

    def _rebuild(self, table_size: int) -> None:
        self._table = np.full(max(table_size, 32), -1, dtype=np.int32)
        compiled_call(rebuild_table, self._keys, self.n, self._table)

    def _limit(self) -> int:
        return min(len(self._keys), int(_MAX_LOAD * len(self._table)))

    def __len__(self) -> int:
        return self.n

    @property
    def nbytes(self) -> int:
        """Bytes held by the map's arrays (allocated, slack included) and hash table."""
        return (
            sum(a.nbytes for a in (self._keys, self._hits, self._ranges, self._conf, self._count))
            + self._table.nbytes
        )

    # fusion ------------------------------------------------------------------------------
    def integrate(
        self,
        points: np.ndarray,
        origin: np.ndarray,
        probs: np.ndarray | None = None,
        skip_class: int = -1,
        max_range: float | None = None,
    ) -> int:
        """Fuse one scan's points.

        Args:
            points: (N, 3) float64 (or float32) world coordinates (m).
            origin: (3,) the vehicle origin at the scan's time; range = distance to it.
            probs: (N, C) float32 class probabilities per point, a NaN row where no camera
                saw the point; None = no semantics at all (hits only).
            skip_class: points whose most likely class is this one are left out entirely
                (LiDAR returns from water); -1 = none. Decided before ``max_range``: a far
                point classed water is still left out.
            max_range: points farther than this from ``origin`` (m) count as hits but add
                no class (``MapOptions.semantic_range``); None = no limit.

        Returns:
            the number of points left out for ``skip_class``.
        """
        points = np.ascontiguousarray(points)
        if probs is None:
            probs = np.empty((len(points), 0), dtype=np.float32)
        elif probs.shape != (len(points), self.num_classes):
            raise ValueError(f"probs must be (N, {self.num_classes}), got {probs.shape}")
        probs = np.ascontiguousarray(probs, dtype=np.float32)
        origin = np.asarray(origin, dtype=np.float64)
        start = skipped = 0
        while start < len(points):
            start, self.n, rejected, skip = compiled_call(
                fusion._integrate,
                self._code,
                points,
                probs,
                origin,
                1.0 / self.voxel_size,
                start,
                self._keys,
                self._hits,
                self._ranges,
                self._conf,
                self._count,
                self._table,
                self.n,
                self._limit(),
                skip_class,
                np.inf if max_range is None else float(max_range),
            )
            self.rejected += rejected
            skipped += skip
            if start < len(points):
                # Out of rows or table load: grow whichever is full, then go on from there.
                if self.n >= len(self._keys):
                    self._grow(int(len(self._keys) * _GROWTH) + 1024)
                if self.n >= int(_MAX_LOAD * len(self._table)):
                    self._rebuild(int(max(self.n, len(self._keys)) / _REBUILD_LOAD) + 1)
        return skipped

    # access ------------------------------------------------------------------------------
    def state(self) -> VoxelState:
        """A copy of every voxel's raw state."""
        n = self.n
        return VoxelState(
            self._keys[:n].copy(),
            self._hits[:n].copy(),
            self._ranges[:n].copy(),
            self._conf[:n].copy(),
            self._count[:n].copy() if self.method == "average" else None,
        )

    def classes_of(self, index: np.ndarray) -> np.ndarray:
        """Current argmax class of some voxels.

        Args:
            index: (M, 3) int voxel indices (ix, iy, iz).

        Returns:
            (M,) int16 class, -1 where the voxel is absent or has no semantics yet.
        """
        queries = pack_keys(np.asarray(index, dtype=np.int64).reshape(-1, 3))
        rows = compiled_call(lookup_rows, self._keys[: self.n], self._table, queries)
        found = rows >= 0
        out = np.full(len(queries), -1, dtype=np.int16)
        if found.any():
            hit = rows[found]
            out[found] = fusion.finalize(self.method, self._ranges[hit], self._conf[hit])[1]
        return out

    def centres(self) -> np.ndarray:
        """(V, 3) float64 voxel centres (m)."""
        return (unpack_keys(self._keys[: self.n]) + 0.5) * self.voxel_size

    def pop_far(self, position: np.ndarray, window: float) -> VoxelState:
        """Remove and return the voxels farther than ``window`` m from ``position``.

        ``position`` is (3,) in metres; a voxel's distance is its centre's. The map keeps the
        rest (compacted, table rebuilt).
        """
        far = compiled_call(
            far_mask,
            self._keys,
            self.n,
            self.voxel_size,
            np.asarray(position, dtype=np.float64),
            float(window),
        )
        if not far.any():
            return VoxelState(
                *self._fresh(0)[:4], None if self.method != "average" else np.zeros(0, np.uint32)
            )
        n = self.n
        arrays = (self._keys, self._hits, self._ranges, self._conf)
        popped = VoxelState(
            *(a[:n][far] for a in arrays),
            self._count[:n][far] if self.method == "average" else None,
        )
        keep = ~far
        kept = (
            [a[:n][keep] for a in (*arrays, self._count)]
            if self.method == "average"
            else [a[:n][keep] for a in arrays]
        )
        self.n = int(keep.sum())
        self._allocate(int(self.n * _GROWTH) + 1024)
        self._keys[: self.n] = kept[0]
        self._hits[: self.n] = kept[1]
        self._ranges[: self.n] = kept[2]
        self._conf[: self.n] = kept[3]
        if self.method == "average":
            self._count[: self.n] = kept[4]
        self._rebuild(int(len(self._keys) / _REBUILD_LOAD) + 1)
        return popped
