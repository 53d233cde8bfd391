"""The sparse hashed semantic voxel map (``docs/formats.md``, "The semantic voxel map").

Voxel (ix, iy, iz) = floor(world / voxel_size). Each voxel holds its hit count, the range of
the measurement its class came from and the fusion rule's class state (see ``fusion``).
Storage is one open-addressing table of 16-byte records (``hashing.RECORD``: key, hits,
range in uint16 cm, the range rule's packed class and confidence); the baselines keep their
(C,) float32 state per slot beside it. The table grows when its load passes
:data:`MAX_LOAD` and is rebuilt at :data:`TARGET_LOAD`, so the range rule holds 16 / load:
18.8-22.9 bytes per voxel (16 / 0.85 to 16 / 0.7), every allocated byte counted.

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
    EMPTY,
    NO_RANGE,
    RECORD,
    far_mask,
    lookup_slots,
    move_records,
    pack_keys,
    unpack_keys,
)

#: Table load that triggers a rebuild (linear probing stays short up to here) ...
MAX_LOAD = 0.85
#: ... and the load it is rebuilt at.
TARGET_LOAD = 0.7


@dataclass
class VoxelState:
    """Raw per-voxel state of some voxels (rows aligned).

    Attributes:
        keys: (V,) int64 packed voxel keys (``hashing.pack_keys``).
        hits: (V,) uint32 LiDAR / stereo points that fell in the voxel.
        range: (V,) uint16 range (cm) of the measurement behind the class; NO_RANGE = none.
        conf: the rule's class state: (V,) uint16 packed labels for range
            (``fusion.pack_label``), (V, C) float32 for the baselines.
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
        capacity: voxels the first table holds at :data:`TARGET_LOAD`.

    Attributes:
        rejected: points left out for lying outside the key range or being NaN.
        off_map: points fused without a class because their class is one the map cannot
            hold (``integrate(..., map_classes=...)``).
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
        self._label_q = fusion.label_base(self.num_classes) if method == "range" else 1
        self.n = 0
        self.rejected = 0
        self.off_map = 0
        self._allocate(self._slots_for(max(int(capacity), 16)))

    # storage -----------------------------------------------------------------------------
    @staticmethod
    def _slots_for(voxels: int) -> int:
        return max(int(voxels / TARGET_LOAD) + 1, 32)

    def _allocate(self, slots: int) -> None:
        self._table = np.zeros(slots, dtype=RECORD)
        self._table["key"] = EMPTY
        self._table["range"] = NO_RANGE
        baseline = self.method != "range"
        self._conf = np.zeros((slots if baseline else 0, self.num_classes), np.float32)
        self._count = np.zeros(slots if self.method == "average" else 0, np.uint32)

    def _move_in(
        self,
        keys: np.ndarray,
        hits: np.ndarray,
        ranges: np.ndarray,
        labels: np.ndarray,
        conf: np.ndarray,
        count: np.ndarray,
    ) -> None:
        """Insert voxels into the (fresh) table: (S,) arrays as ``hashing.move_records``."""
        table = self._table
        compiled_call(
            move_records,
            keys,
            hits,
            ranges,
            labels,
            conf,
            count,
            table["key"],
            table["hits"],
            table["range"],
            table["label"],
            self._conf,
            self._count,
        )
        self.n = int(np.count_nonzero(table["key"] != EMPTY))

    def _resize(self, slots: int) -> None:
        old, conf, count = self._table, self._conf, self._count
        self._allocate(slots)
        self._move_in(old["key"], old["hits"], old["range"], old["label"], conf, count)

    def __len__(self) -> int:
        return self.n

    @property
    def nbytes(self) -> int:
        """Bytes held by the map: the table of records (free slots included) and any state."""
        return self._table.nbytes + self._conf.nbytes + self._count.nbytes

    # fusion ------------------------------------------------------------------------------
    def integrate(
        self,
        points: np.ndarray,
        origin: np.ndarray,
        probs: np.ndarray | None = None,
        *,
        skip_class: int = -1,
        max_range: float | None = None,
        map_classes: np.ndarray | None = None,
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
            map_classes: (C,) bool, the classes the map may hold
                (``Ontology.map_classes``): applied as ``class_roles.keep_map_classes``
                would (points classed otherwise are hits only, counted in
                :attr:`off_map`; the rest renormalised). None = every class.

        Returns:
            the number of points left out for ``skip_class``.
        """
        points = np.ascontiguousarray(points)
        if probs is None:
            probs = np.empty((len(points), 0), dtype=np.float32)
        elif probs.shape != (len(points), self.num_classes):
            raise ValueError(f"probs must be (N, {self.num_classes}), got {probs.shape}")
        probs = np.ascontiguousarray(probs, dtype=np.float32)
        restrict = map_classes is not None and not bool(np.all(map_classes))
        mask = (
            np.ones(self.num_classes, np.bool_)
            if map_classes is None
            else np.asarray(map_classes, np.bool_)
        )
        origin = np.asarray(origin, dtype=np.float64)
        start = skipped = 0
        while start < len(points):
            table = self._table
            start, self.n, rejected, skip, off, _ = compiled_call(
                fusion._integrate,
                self._code,
                points,
                probs,
                origin,
                1.0 / self.voxel_size,
                start,
                table["key"],
                table["hits"],
                table["range"],
                table["label"],
                self._conf,
                self._count,
                self.n,
                int(MAX_LOAD * len(table)),
                skip_class,
                np.inf if max_range is None else float(max_range),
                mask,
                restrict,
                self._label_q,
            )
            self.rejected += rejected
            self.off_map += off
            skipped += skip
            if start < len(points):  # the table is at MAX_LOAD: rebuild it larger
                self._resize(self._slots_for(self.n + 1))
        return skipped

    # access ------------------------------------------------------------------------------
    def state(self) -> VoxelState:
        """A copy of every voxel's raw state, sorted by key."""
        used = np.flatnonzero(self._table["key"] != EMPTY)
        return self._take(used[np.argsort(self._table["key"][used])])

    def _take(self, slots: np.ndarray) -> VoxelState:
        """A copy of the state of some occupied slots: (S,) bool mask or (V,) int indices."""
        records = self._table[slots]
        field = lambda name: np.ascontiguousarray(records[name])  # noqa: E731
        return VoxelState(
            field("key"),
            field("hits"),
            field("range"),
            field("label") if self.method == "range" else self._conf[slots],
            self._count[slots] if self.method == "average" else None,
        )

    def classes_of(self, index: np.ndarray) -> np.ndarray:
        """Current argmax class of some voxels.

        Args:
            index: (M, 3) int voxel indices (ix, iy, iz).

        Returns:
            (M,) int16 class, -1 where the voxel is absent or has no semantics yet.
        """
        queries = pack_keys(np.asarray(index, dtype=np.int64).reshape(-1, 3))
        slots = compiled_call(lookup_slots, self._table["key"], queries)
        found = slots >= 0
        out = np.full(len(queries), -1, dtype=np.int16)
        if found.any():
            hit = slots[found]
            state = self._table["label"][hit] if self.method == "range" else self._conf[hit]
            out[found] = fusion.finalize(
                self.method, self._table["range"][hit], state, num_classes=self.num_classes
            )[1]
        return out

    def centres(self) -> np.ndarray:
        """(V, 3) float64 voxel centres (m), in table order."""
        keys = self._table["key"]
        return (unpack_keys(keys[keys != EMPTY]) + 0.5) * self.voxel_size

    def pop_far(self, position: np.ndarray, window: float) -> VoxelState:
        """Remove and return the voxels farther than ``window`` m from ``position``.

        ``position`` is (3,) in metres; a voxel's distance is its centre's. The map keeps the
        rest in a table rebuilt at :data:`TARGET_LOAD` (it shrinks with the voxels kept).
        """
        far = compiled_call(
            far_mask,
            self._table["key"],
            self.voxel_size,
            np.asarray(position, dtype=np.float64),
            float(window),
        )
        if not far.any():
            return self._take(far)
        popped = self._take(far)
        old, conf, count = self._table, self._conf, self._count
        old["key"][far] = EMPTY  # the near voxels move into a table sized for them
        self._allocate(self._slots_for(max(self.n - len(popped), 16)))
        self._move_in(old["key"], old["hits"], old["range"], old["label"], conf, count)
        return popped
