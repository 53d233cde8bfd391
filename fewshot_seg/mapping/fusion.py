"""Semantic fusion rules: the paper's range-based fusion and three baselines.

Each rule is a compiled per-point update of one voxel's state (numba; see ``hashing`` for
why), a merge of partial states (for tiles flushed to disk and read back) and a finalisation
into class probabilities.

- ``range`` (Atha et al.): a voxel keeps the class and confidence measured at the smallest
  range R; a new measurement (C', R') replaces them when R' < R and C' is not NaN. Processing a
  scan's points in sequence with this rule gives exactly "within a scan the closest point of a
  voxel wins". The voxel keeps the argmax class and its confidence only, packed in a uint16
  label (:func:`pack_label`: class * Q + round(p * (Q - 1)), Q = 65536 // C, a resolution of
  9e-5 for C = 6), and R as uint16 centimetres: 16 bytes a voxel with its key and hits
  (``hashing.RECORD``). Two measurements within the same centimetre: the first one stays.
- ``bayes`` (Kimera-Semantics style): the log-posterior is the sum of the log-likelihoods
  log(max(p, eps)) of every measurement, from a uniform prior; it is shifted so its maximum is
  0 after each update (the shift cancels in the softmax) and floored at -LOG_FLOOR so float32
  never underflows.
- ``vote``: a per-class count of every measurement's argmax.
- ``average``: the running mean of the probability vectors.

The baselines keep every class's float32 state beside the record (4C bytes a voxel more).
Points without semantics (NaN probabilities) add hits only, for every rule. The kernel also
applies the map's class restriction (``class_roles.keep_map_classes``, the same rule) when it
is given the ontology's map classes, so that LiDAR points need no (N, C) pass of their own.
"""

from __future__ import annotations

import numba
import numpy as np

from fewshot_seg.mapping.hashing import MAX_RANGE_CM, NO_RANGE, find_slot, home_slot, voxel_key

FUSION_METHODS = ("range", "bayes", "vote", "average")
BAYES_EPS = 1e-4
LOG_FLOOR = 60.0
#: Points whose home slots the kernel loads ahead of their update (see ``_integrate``).
PREFETCH_BLOCK = 32
#: Centimetres per metre of the stored range.
RANGE_SCALE = 100.0


def label_base(num_classes: int) -> int:
    """Q of the packed label: the confidence steps per class (65536 // C)."""
    if not 1 <= num_classes <= 256:
        raise ValueError(f"the range rule packs 1..256 classes, got {num_classes}")
    return 65536 // num_classes


def pack_label(cls: np.ndarray, conf: np.ndarray, num_classes: int) -> np.ndarray:
    """(V,) uint16 labels of (V,) int classes and (V,) float confidences in [0, 1]."""
    q = label_base(num_classes)
    steps = np.floor(np.clip(conf, 0.0, 1.0) * (q - 1) + 0.5).astype(np.int64)
    return (np.asarray(cls, np.int64) * q + steps).astype(np.uint16)


def unpack_label(label: np.ndarray, num_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """(V,) uint16 labels -> (V,) int16 classes and (V,) float32 confidences."""
    q = label_base(num_classes)
    label = np.asarray(label, np.int64)
    return (label // q).astype(np.int16), ((label % q) / (q - 1)).astype(np.float32)


def state_dtype(method: str) -> np.dtype:
    """Dtype of a rule's class state: the packed uint16 label (range) or float32 per class."""
    return np.dtype(np.uint16) if method == "range" else np.dtype(np.float32)


@numba.njit(cache=True, nogil=True)
def _integrate(
    method,
    points,
    probs,
    origin,
    inv_size,
    start,
    keys,
    hits,
    ranges,
    labels,
    conf,
    count,
    n,
    limit,
    skip_class,
    max_range,
    map_classes,
    restrict,
    label_q,
):
    """Fuse points ``start..`` into the table; stop early when ``limit`` slots are in use.

    ``keys``/``hits``/``ranges``/``labels`` are the table's record fields, ``conf`` (S, C)
    float32 and ``count`` (S,) uint32 the baselines' per-slot state (empty for range).
    With ``restrict``, a point whose argmax is not in ``map_classes`` ((C,) bool) is a hit
    without a class and the others are renormalised over the map classes. Points whose
    argmax is ``skip_class`` (>= 0) are left out entirely; points farther than
    ``max_range`` (m) from ``origin`` count as hits but carry no class.
    Returns (index of the first point not processed, new slot count, points rejected for
    being out of the key range or NaN, points skipped for their class, points whose class
    the map cannot hold, a checksum of the prefetching loads that keeps them alive).
    """
    ox, oy, oz = origin[0], origin[1], origin[2]
    num_classes = probs.shape[1]
    rejected = 0
    skipped = 0
    off_map = 0
    last_key = -1
    last_pos = -1
    size = keys.shape[0]
    block_keys = np.empty(PREFETCH_BLOCK, dtype=np.int64)
    sink = 0
    for j in range(start, points.shape[0]):
        b = (j - start) % PREFETCH_BLOCK
        if b == 0:
            # Read the home slot of the next block's points first: these loads do not depend
            # on each other, so the CPU overlaps their cache misses (a table larger than the
            # cache costs one miss a point, which the update loop alone would serialise).
            for i in range(min(PREFETCH_BLOCK, points.shape[0] - j)):
                k = voxel_key(points[j + i, 0], points[j + i, 1], points[j + i, 2], inv_size)
                block_keys[i] = k
                if k >= 0:
                    sink += keys[home_slot(k, size)]
        valid = num_classes > 0
        best = 0
        total = np.float32(0.0)
        for c in range(num_classes):
            v = probs[j, c]
            if not np.isfinite(v):
                valid = False
                break
            if v > probs[j, best]:
                best = c
            if not restrict or map_classes[c]:
                total += v
        if valid and restrict:
            if not map_classes[best]:
                off_map += 1
                valid = False
            elif not total > 0:  # nothing left to renormalise: no measurement
                valid = False
        if valid and best == skip_class:
            skipped += 1
            continue
        x, y, z = points[j, 0], points[j, 1], points[j, 2]
        key = block_keys[b]
        if key < 0:
            rejected += 1
            continue
        if key == last_key:  # consecutive LiDAR returns often share a voxel
            pos = last_pos
        else:
            pos = find_slot(key, keys)
            if keys[pos] != key:
                if n >= limit:
                    return j, n, rejected, skipped, off_map, sink
                keys[pos] = key
                n += 1
            last_key, last_pos = key, pos
        hits[pos] += 1
        if not valid:
            continue
        r = np.float32(np.sqrt((x - ox) ** 2 + (y - oy) ** 2 + (z - oz) ** 2))
        if r > max_range:
            continue
        rq = min(np.int64(np.float64(r) * RANGE_SCALE + 0.5), MAX_RANGE_CM)
        scale = np.float32(1.0) / total if restrict else np.float32(1.0)
        if method == 0:  # range: the closest measurement wins
            if rq < ranges[pos]:
                ranges[pos] = rq
                p = min(max(probs[j, best] * scale, 0.0), 1.0)
                labels[pos] = best * label_q + np.int64(p * (label_q - 1) + 0.5)
            continue
        if rq < ranges[pos]:
            ranges[pos] = rq
        if method == 1:  # bayes: add log-likelihoods, keep the maximum at 0
            top = -np.inf
            for c in range(num_classes):
                p = probs[j, c] * scale if not restrict or map_classes[c] else np.float32(0.0)
                v = conf[pos, c] + np.log(max(p, BAYES_EPS))
                conf[pos, c] = v
                top = max(top, v)
            for c in range(num_classes):
                conf[pos, c] = max(conf[pos, c] - top, -LOG_FLOOR)
        elif method == 2:  # vote: count the argmax
            conf[pos, best] += 1.0
        else:  # average: running mean
            count[pos] += 1
            w = 1.0 / count[pos]
            for c in range(num_classes):
                p = probs[j, c] * scale if not restrict or map_classes[c] else np.float32(0.0)
                conf[pos, c] += (p - conf[pos, c]) * w
    return points.shape[0], n, rejected, skipped, off_map, sink


def method_code(method: str) -> int:
    """Integer code of a fusion rule for the compiled kernel."""
    try:
        return FUSION_METHODS.index(method)
    except ValueError:
        raise ValueError(
            f"unknown fusion {method!r} (known: {', '.join(FUSION_METHODS)})"
        ) from None


def finalize(
    method: str, ranges: np.ndarray, state: np.ndarray, *, num_classes: int
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """Classes, confidences and ranges of voxels from their raw state.

    Args:
        method: the fusion rule.
        ranges: (V,) uint16 range (cm) of the (closest) measurement, NO_RANGE where none.
        state: the rule's class state: (V,) uint16 packed labels (range) or (V, C) float32.
        num_classes: C.

    Returns:
        ``(probs, cls, confidence, range)``: (V, C) float32 probabilities (NaN without
        semantics; None for range, which keeps the class's confidence only), (V,) int16
        class (-1 without semantics), (V,) float32 confidence of that class (NaN without)
        and (V,) float32 range (m, NaN without).
    """
    seen = ranges != NO_RANGE
    metres = np.where(seen, ranges / np.float32(RANGE_SCALE), np.nan).astype(np.float32)
    if method == "range":
        cls, confidence = unpack_label(state, num_classes)
        return (
            None,
            np.where(seen, cls, -1).astype(np.int16),
            np.where(seen, confidence, np.nan).astype(np.float32),
            metres,
        )
    if method == "bayes":
        logits = state.astype(np.float64)
        logits -= logits.max(axis=1, keepdims=True) if len(logits) else 0
        e = np.exp(logits)
        probs = (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
    elif method == "vote":
        total = state.sum(axis=1, keepdims=True)
        probs = (state / np.where(total > 0, total, 1)).astype(np.float32)
    else:
        probs = state.astype(np.float32)
    probs[~seen] = np.nan
    cls = np.where(seen, np.argmax(np.nan_to_num(probs, nan=-1.0), axis=1), -1).astype(np.int16)
    confidence = np.full(len(cls), np.nan, np.float32)
    confidence[seen] = probs[seen, cls[seen]] if seen.any() else confidence[seen]
    return probs, cls, confidence, metres


def merge_states(
    method: str,
    keys: np.ndarray,
    *,
    hits: np.ndarray,
    ranges: np.ndarray,
    conf: np.ndarray,
    count: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Combine rows with the same voxel key (tiles flushed at different times).

    Rows are partial states of the same rule in the order they were measured (older tiles
    first); combining them gives the state that fusing all their measurements into one voxel
    would have given (exactly for range, where the first of equal ranges stays as in the
    kernel, and vote; bayes up to the log floor; average as a count-weighted mean). Inputs
    are (V,) / (V, C) arrays as stored (``ranges`` uint16 cm); outputs are the same arrays
    with unique keys, sorted by key.
    """
    order = np.argsort(keys, kind="stable")
    keys, hits, ranges, conf = keys[order], hits[order], ranges[order], conf[order]
    count = count[order] if count is not None else None
    if len(keys) == 0:
        return keys, hits, ranges, conf, count
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    if len(starts) == len(keys):
        return keys, hits, ranges, conf, count
    out_hits = np.add.reduceat(hits.astype(np.uint64), starts).astype(np.uint32)
    out_ranges = np.minimum.reduceat(ranges, starts)
    group = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(keys)]))
    if method == "range":
        # The first row holding the group's smallest range keeps its label.
        is_min = np.flatnonzero(ranges == out_ranges[group])  # unmeasured groups: every row
        first = is_min[np.r_[True, group[is_min][1:] != group[is_min][:-1]]]
        out_conf = conf[first]
    elif method == "bayes":
        summed = np.add.reduceat(conf.astype(np.float64), starts)
        summed -= summed.max(axis=1, keepdims=True)
        out_conf = np.maximum(summed, -LOG_FLOOR).astype(np.float32)
    elif method == "vote":
        out_conf = np.add.reduceat(conf, starts).astype(np.float32)
    else:
        assert count is not None, "the average rule's state has a count"
        weights = count.astype(np.float64)[:, None]
        total = np.add.reduceat(weights, starts)
        mean = np.add.reduceat(conf * weights, starts) / np.where(total > 0, total, 1)
        out_conf = mean.astype(np.float32)
        count = total[:, 0].astype(np.uint32)
    if method != "average" and count is not None:
        count = np.add.reduceat(count, starts)
    return keys[starts], out_hits, out_ranges, out_conf, count
