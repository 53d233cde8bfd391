"""Voxel keys and the open-addressing hash table behind the sparse voxel map.

Why numba: a hashed voxel map needs a hash table, and numpy has none. The numpy alternatives
cost O(map size) per scan (a sorted key array needs every per-voxel array shifted to insert:
35 ms to insert 30k voxels into a 1M-voxel map on this machine) or several full sorts per scan;
torch has no hash map either. Compiled with numba, one pass over the points does the voxel
key, the table look-up and the fusion update with O(points) work and no temporary arrays.

A voxel key packs (ix, iy, iz) = floor(world / voxel_size), each offset by 2**20 into 21 bits,
into one non-negative int64: +-2**20 voxels per axis is +-210 km at 0.2 m voxels.

The table is the voxel storage itself: one 16-byte :data:`RECORD` per slot (key, hits, range,
label), ``key == EMPTY`` for a free slot, probed linearly from a Fibonacci hash reduced to the
table size by a multiply-shift (so its size need not be a power of two). A look-up and the
update it leads to touch one cache line: no row indirection, no separate key array. The
kernels take the record fields as strided views (``table["key"]`` ...), which numba indexes
like any array.
"""

from __future__ import annotations

import numba
import numpy as np

AXIS_BITS = 21
AXIS_OFFSET = 1 << (AXIS_BITS - 1)
AXIS_MASK = (1 << AXIS_BITS) - 1
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)

#: One slot of the table (16 bytes): the packed voxel key (EMPTY = free), the points that fell
#: in the voxel, the range of the measurement behind its class (uint16 cm, NO_RANGE = none)
#: and, for the range rule, the class and its confidence packed (``fusion.pack_label``).
RECORD = np.dtype([("key", "<i8"), ("hits", "<u4"), ("range", "<u2"), ("label", "<u2")])
EMPTY = -1
#: ``range`` of a voxel without semantics; measured ranges saturate at MAX_RANGE_CM.
NO_RANGE = 65535
MAX_RANGE_CM = 65534


def pack_keys(index: np.ndarray) -> np.ndarray:
    """(N, 3) int voxel indices -> (N,) int64 keys (indices must be within +-2**20)."""
    index = np.asarray(index, dtype=np.int64) + AXIS_OFFSET
    return (index[:, 0] << (2 * AXIS_BITS)) | (index[:, 1] << AXIS_BITS) | index[:, 2]


def unpack_keys(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 keys -> (N, 3) int64 voxel indices (ix, iy, iz)."""
    keys = np.asarray(keys, dtype=np.int64)
    out = np.empty((len(keys), 3), dtype=np.int64)
    out[:, 0] = (keys >> (2 * AXIS_BITS)) & AXIS_MASK
    out[:, 1] = (keys >> AXIS_BITS) & AXIS_MASK
    out[:, 2] = keys & AXIS_MASK
    return out - AXIS_OFFSET


@numba.njit(cache=True, inline="always")
def voxel_key(x: float, y: float, z: float, inv_size: float) -> int:
    """Key of the voxel holding point (x, y, z); -1 when outside the key range or NaN."""
    fx = np.floor(x * inv_size)
    fy = np.floor(y * inv_size)
    fz = np.floor(z * inv_size)
    lim = AXIS_OFFSET
    # Written so that NaN fails every comparison and is rejected.
    if not (-lim <= fx < lim and -lim <= fy < lim and -lim <= fz < lim):
        return -1
    ix = np.int64(fx) + lim
    iy = np.int64(fy) + lim
    iz = np.int64(fz) + lim
    return (ix << (2 * AXIS_BITS)) | (iy << AXIS_BITS) | iz


@numba.njit(cache=True, inline="always")
def home_slot(key: int, table_size: int) -> int:
    """First table position probed for ``key``: Fibonacci hashing onto [0, table_size)."""
    h = (np.uint64(key) * _GOLDEN) >> np.uint64(32)
    return np.int64((h * np.uint64(table_size)) >> np.uint64(32))


@numba.njit(cache=True, inline="always")
def find_slot(key: int, keys: np.ndarray) -> int:
    """Slot of ``key`` in the table whose key field is ``keys``, or the free slot it would take."""
    size = keys.shape[0]
    pos = home_slot(key, size)
    while True:
        k = keys[pos]
        if k == key or k == EMPTY:
            return pos
        pos += 1
        if pos == size:
            pos = 0


@numba.njit(cache=True)
def move_records(
    keys,
    hits,
    ranges,
    labels,
    conf,
    count,
    table_keys,
    to_hits,
    to_ranges,
    to_labels,
    to_conf,
    to_count,
):
    """Insert voxels into an empty table: its record fields ``table_keys``, ``to_*``.

    The voxels are (S,) arrays (``keys`` EMPTY where there is none: an old table's slots),
    ``conf`` (S, C) float32 and ``count`` (S,) uint32 their per-slot state where the rule has
    one (empty arrays where not). One pass, no temporaries: how the table grows, and how
    :meth:`~fewshot_seg.mapping.voxel_map.VoxelMap.pop_far` keeps the near voxels.
    """
    with_conf = conf.shape[0] > 0
    with_count = count.shape[0] > 0
    for i in range(keys.shape[0]):
        key = keys[i]
        if key == EMPTY:
            continue
        pos = find_slot(key, table_keys)
        table_keys[pos] = key
        to_hits[pos] = hits[i]
        to_ranges[pos] = ranges[i]
        to_labels[pos] = labels[i]
        if with_conf:
            for c in range(conf.shape[1]):
                to_conf[pos, c] = conf[i, c]
        if with_count:
            to_count[pos] = count[i]


@numba.njit(cache=True)
def lookup_slots(keys: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Slot of each query key in the table (key field ``keys``), -1 where absent. (M,) int64."""
    out = np.empty(queries.shape[0], dtype=np.int64)
    for i in range(queries.shape[0]):
        pos = find_slot(queries[i], keys)
        out[i] = pos if keys[pos] == queries[i] else -1
    return out


@numba.njit(cache=True)
def far_mask(
    keys: np.ndarray, voxel_size: float, position: np.ndarray, radius: float
) -> np.ndarray:
    """(S,) bool: occupied slots whose voxel centre is farther than ``radius`` (m).

    ``position`` is (3,) m; computed without (S, 3) temporaries.
    """
    n = keys.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    r2 = radius * radius
    for i in range(n):
        key = keys[i]
        if key == EMPTY:
            continue
        x = (((key >> (2 * AXIS_BITS)) & AXIS_MASK) - AXIS_OFFSET + 0.5) * voxel_size
        y = (((key >> AXIS_BITS) & AXIS_MASK) - AXIS_OFFSET + 0.5) * voxel_size
        z = ((key & AXIS_MASK) - AXIS_OFFSET + 0.5) * voxel_size
        dx, dy, dz = x - position[0], y - position[1], z - position[2]
        out[i] = dx * dx + dy * dy + dz * dz > r2
    return out
