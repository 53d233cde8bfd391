"""Semantic fusion rules: the paper's range-based fusion and three baselines.

Each rule is a compiled per-point update of one voxel's state (numba; see ``hashing`` for
why), a merge of partial states (for tiles flushed to disk and read back) and a finalisation
into class probabilities.

- ``range`` (Atha et al.): a voxel keeps the confidences C measured at the smallest range R;
  a new measurement (C', R') replaces them when R' < R and C' is not NaN. Processing a scan's
  points in sequence with this rule gives exactly "within a scan the closest point of a voxel
  wins". Confidences are stored as uint16 (p * 65535, resolution 1.5e-5) to keep the map at
  under 40 bytes per voxel.
- ``bayes`` (Kimera-Semantics style): the log-posterior is the sum of the log-likelihoods
  log(max(p, eps)) of every measurement, from a uniform prior; it is shifted so its maximum is
  0 after each update (the shift cancels in the softmax) and floored at -LOG_FLOOR so float32
  never underflows.
- ``vote``: a per-class count of every measurement's argmax.
- ``average``: the running mean of the probability vectors.

Points without semantics (NaN probabilities) add hits only, for every rule.
"""

from __future__ import annotations

import numba
import numpy as np

from fewshot_seg.mapping.hashing import find_slot, voxel_key

FUSION_METHODS = ("range", "bayes", "vote", "average")
CONF_SCALE = 65535.0
BAYES_EPS = 1e-4
LOG_FLOOR = 60.0


def conf_dtype(method: str) -> np.dtype:
    """Storage dtype of a rule's per-voxel class state."""
    return np.dtype(np.uint16) if method == "range" else np.dtype(np.float32)


@numba.njit(cache=True, inline="always")
def _row(key, keys, table, n, limit):
    """Row of ``key``, inserting it as row ``n`` when new. Returns (row, n); row -2 = full."""
    pos, row = find_slot(key, keys, table)
    if row >= 0:
        return row, n
    if n >= limit:
        return -2, n
    keys[n] = key
    table[pos] = n
    return n, n + 1


@numba.njit(cache=True, inline="always")
def _valid(probs, j):
    for c in range(probs.shape[1]):
        if not np.isfinite(probs[j, c]):
            return False
    return probs.shape[1] > 0


@numba.njit(cache=True)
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
    conf,
    count,
    table,
    n,
    limit,
    skip_class,
    max_range,
):
    """Fuse points ``start..`` into the map; stop early when ``limit`` rows are in use.

    Points whose argmax is ``skip_class`` (>= 0) are left out entirely; points farther than
    ``max_range`` (m) from ``origin`` count as hits but carry no class.
    Returns (index of the first point not processed, new row count, points rejected for
    being out of the key range or NaN, points skipped for their class).
    """
    ox, oy, oz = origin[0], origin[1], origin[2]
    num_classes = probs.shape[1]
    rejected = 0
    skipped = 0
    last_key = -1
    last_row = -1
    for j in range(start, points.shape[0]):
        valid = _valid(probs, j)
        if valid and skip_class >= 0:
            best_c = 0
            for c in range(1, num_classes):
                if probs[j, c] > probs[j, best_c]:
                    best_c = c
            if best_c == skip_class:
                skipped += 1
                continue
        x, y, z = points[j, 0], points[j, 1], points[j, 2]
        key = voxel_key(x, y, z, inv_size)
        if key < 0:
            rejected += 1
            continue
        if key == last_key:  # consecutive LiDAR returns often share a voxel
            row = last_row
        else:
            row, n = _row(key, keys, table, n, limit)
            if row == -2:
                return j, n, rejected, skipped
            last_key, last_row = key, row
        hits[row] += 1
        if not valid:
            continue
        r = np.float32(np.sqrt((x - ox) ** 2 + (y - oy) ** 2 + (z - oz) ** 2))
        if r > max_range:
            continue
        if method == 0:  # range: the closest measurement wins
            if r < ranges[row]:
                ranges[row] = r
                for c in range(num_classes):
                    p = min(max(probs[j, c], 0.0), 1.0)
                    conf[row, c] = np.uint16(p * CONF_SCALE + 0.5)
            continue
        if r < ranges[row]:
            ranges[row] = r
        if method == 1:  # bayes: add log-likelihoods, keep the maximum at 0
            best = -np.inf
            for c in range(num_classes):
                v = conf[row, c] + np.log(max(probs[j, c], BAYES_EPS))
                conf[row, c] = v
                best = max(best, v)
            for c in range(num_classes):
                conf[row, c] = max(conf[row, c] - best, -LOG_FLOOR)
        elif method == 2:  # vote: count the argmax
            best_c = 0
            for c in range(1, num_classes):
                if probs[j, c] > probs[j, best_c]:
                    best_c = c
            conf[row, best_c] += 1.0
        else:  # average: running mean
            count[row] += 1
            w = 1.0 / count[row]
            for c in range(num_classes):
                conf[row, c] += (probs[j, c] - conf[row, c]) * w
    return points.shape[0], n, rejected, skipped


def method_code(method: str) -> int:
    """Integer code of a fusion rule for the compiled kernel."""
    try:
        return FUSION_METHODS.index(method)
    except ValueError:
        raise ValueError(
            f"unknown fusion {method!r} (known: {', '.join(FUSION_METHODS)})"
        ) from None


def finalize(
    method: str, ranges: np.ndarray, conf: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Class probabilities of voxels from their raw state.

    Args:
        method: the fusion rule.
        ranges: (V,) float32 range (m) of the (closest) measurement, inf where none.
        conf: (V, C) raw state (uint16 or float32, as :func:`conf_dtype`).

    Returns:
        ``(probs, cls, range)``: (V, C) float32 probabilities (NaN without semantics),
        (V,) int16 argmax class (-1 without semantics), (V,) float32 range (NaN without).
    """
    seen = np.isfinite(ranges)
    if method == "range":
        probs = conf.astype(np.float32) / np.float32(CONF_SCALE)
    elif method == "bayes":
        logits = conf.astype(np.float64)
        logits -= logits.max(axis=1, keepdims=True) if len(logits) else 0
        e = np.exp(logits)
        probs = (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
    elif method == "vote":
        total = conf.sum(axis=1, keepdims=True)
        probs = (conf / np.where(total > 0, total, 1)).astype(np.float32)
    else:
        probs = conf.astype(np.float32)
    probs[~seen] = np.nan
    cls = np.where(seen, np.argmax(np.nan_to_num(probs, nan=-1.0), axis=1), -1).astype(np.int16)
    return probs, cls, np.where(seen, ranges, np.nan).astype(np.float32)


def merge_states(
    method: str,
    keys: np.ndarray,
    hits: np.ndarray,
    ranges: np.ndarray,
    conf: np.ndarray,
    count: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Combine rows with the same voxel key (tiles flushed at different times).

    Rows are partial states of the same rule; combining them gives the state that fusing all
    their measurements into one voxel would have given (exactly for range, vote, bayes up to
    the log floor, average as a count-weighted mean). Inputs are (V,) / (V, C) arrays as
    stored; outputs are the same arrays with unique keys, sorted by key.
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
        # The row holding the group's smallest range keeps its confidences.
        is_min = np.flatnonzero(ranges == out_ranges[group])  # all-inf groups: every row
        first = is_min[np.r_[True, group[is_min][1:] != group[is_min][:-1]]]
        out_conf = conf[first]
    elif method == "bayes":
        summed = np.add.reduceat(conf.astype(np.float64), starts)
        summed -= summed.max(axis=1, keepdims=True)
        out_conf = np.maximum(summed, -LOG_FLOOR).astype(np.float32)
    elif method == "vote":
        out_conf = np.add.reduceat(conf, starts).astype(np.float32)
    else:
        weights = count.astype(np.float64)[:, None]
        total = np.add.reduceat(weights, starts)
        mean = np.add.reduceat(conf * weights, starts) / np.where(total > 0, total, 1)
        out_conf = mean.astype(np.float32)
        count = total[:, 0].astype(np.uint32)
    if method != "average" and count is not None:
        count = np.add.reduceat(count, starts)
    return keys[starts], out_hits, out_ranges, out_conf, count
