"""Voxel map and fusion rules: the paper's range rule, the baselines, tiles and the hash."""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.hashing import NO_RANGE, lookup_slots, pack_keys, unpack_keys
from fewshot_seg.mapping.voxel_map import VoxelMap
from tests.support.ties import assert_argmax_equal

C = 6
VEG, OBST = 2, 3


def onehot(cls: int, p: float = 0.9) -> np.ndarray:
    v = np.full(C, (1 - p) / (C - 1), dtype=np.float32)
    v[cls] = p
    return v


def observe(vmap: VoxelMap, point, origin, probs) -> None:
    vmap.integrate(
        np.array([point], float),
        np.asarray(origin, float),
        None if probs is None else np.array([probs], np.float32),
    )


def final(vmap: VoxelMap):
    s = vmap.state()
    probs, cls, confidence, rng = fusion.finalize(vmap.method, s.range, s.conf, num_classes=C)
    return s, probs if probs is not None else confidence, cls, rng


def test_pop_up_obstacle_survives_far_vegetation() -> None:
    # Seen far as vegetation, then close as obstacle, then far again as vegetation.
    vmap = VoxelMap(0.2, C, "range")
    point = [10.05, 0.05, 0.05]
    observe(vmap, point, [-20, 0, 0], onehot(VEG))
    observe(vmap, point, [8, 0, 0], onehot(OBST))
    observe(vmap, point, [-20, 0, 0], onehot(VEG))
    s, probs, cls, rng = final(vmap)
    assert len(s) == 1 and s.hits[0] == 3
    assert cls[0] == OBST
    assert rng[0] == pytest.approx(np.hypot(2.05, np.hypot(0.05, 0.05)), abs=0.005)  # cm
    assert probs[0] == pytest.approx(0.9, abs=1e-4)  # the class's confidence


@pytest.mark.parametrize("method", ["vote", "average", "bayes"])
def test_baselines_let_the_majority_win(method: str) -> None:
    # The baselines have no notion of range: two far vegetation views outvote the obstacle.
    vmap = VoxelMap(0.2, C, method)
    point = [10.05, 0.05, 0.05]
    for origin, cls in (([-20, 0, 0], VEG), ([8, 0, 0], OBST), ([-20, 0, 0], VEG)):
        observe(vmap, point, origin, onehot(cls))
    _, probs, cls, _ = final(vmap)
    assert cls[0] == VEG
    assert np.nansum(probs[0]) == pytest.approx(1.0, abs=1e-5)


def test_baseline_values() -> None:
    a, b = onehot(VEG, 0.6), onehot(OBST, 0.7)
    point, origin = [1.05, 0.05, 0.05], [0, 0, 0]
    expected = {
        "average": (a + b) / 2,
        "vote": np.eye(C, dtype=np.float32)[[VEG, OBST]].mean(0),
        "bayes": (a * b) / (a * b).sum(),
    }
    for method, want in expected.items():
        vmap = VoxelMap(0.2, C, method)
        observe(vmap, point, origin, a)
        observe(vmap, point, origin, b)
        _, probs, _, _ = final(vmap)
        np.testing.assert_allclose(probs[0], want, atol=1e-5, err_msg=method)


def test_nan_semantics_add_hits_only() -> None:
    vmap = VoxelMap(0.2, C, "range")
    point = [3.05, 0.05, 0.05]
    observe(vmap, point, [0, 0, 0], onehot(VEG))
    before = vmap.state()
    nan = np.full(C, np.nan, dtype=np.float32)
    observe(vmap, point, [2.5, 0, 0], nan)  # closer, but no measurement
    observe(vmap, [5.05, 0.05, 0.05], [0, 0, 0], None)  # no camera at all
    s, probs, cls, rng = final(vmap)
    assert s.hits.tolist() == [2, 1]
    np.testing.assert_array_equal(s.conf[0], before.conf[0])
    assert s.range[0] == before.range[0]
    assert cls.tolist() == [VEG, -1]
    assert np.isnan(rng[1]) and np.isnan(probs[1]).all() and s.range[1] == NO_RANGE


def test_closest_point_of_a_scan_wins_in_any_order() -> None:
    points = np.array([[1.01, 0.01, 0.01], [1.19, 0.19, 0.19]])  # one voxel, two ranges
    probs = np.stack([onehot(VEG), onehot(OBST)])
    results = []
    for order in ([0, 1], [1, 0]):
        vmap = VoxelMap(0.2, C, "range")
        vmap.integrate(points[order], np.zeros(3), probs[order])
        results.append(final(vmap)[2][0])
    assert results == [VEG, VEG]


def test_keys_round_trip_and_bounds() -> None:
    idx = np.array([[0, 0, 0], [-1, 5, -7], [2**20 - 1, -(2**20), 12345]])
    np.testing.assert_array_equal(unpack_keys(pack_keys(idx)), idx)
    vmap = VoxelMap(0.2, C)
    vmap.integrate(np.array([[1e9, 0, 0], [np.nan, 0, 0], [0.1, 0.1, 0.1]]), np.zeros(3))
    assert len(vmap) == 1 and vmap.rejected == 2


def test_growth_keeps_every_voxel_findable() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-200, 200, (60_000, 3))
    vmap = VoxelMap(0.5, C, "range", capacity=16)
    for chunk in np.array_split(points, 7):
        vmap.integrate(chunk, np.zeros(3))
    s = vmap.state()
    unique = np.unique(np.floor(points / 0.5).astype(np.int64), axis=0)
    assert len(vmap) == len(unique) and s.hits.sum() == len(points)
    slots = lookup_slots(vmap._table["key"], pack_keys(unique))
    assert (slots >= 0).all() and len(np.unique(slots)) == len(slots)
    # 16-byte records at a load of 0.7 to 0.85.
    assert 16 / 0.85 - 0.1 <= vmap.nbytes / len(vmap) <= 16 / 0.7 + 0.1


@pytest.mark.parametrize("method", fusion.FUSION_METHODS)
def test_flushed_tiles_merge_to_the_unflushed_map(method: str) -> None:
    rng = np.random.default_rng(1)
    scans = [
        (
            rng.uniform(-30, 30, (3000, 3)),
            rng.uniform(-5, 5, 3),
            rng.dirichlet(np.ones(C), 3000).astype(np.float32),
        )
        for _ in range(6)
    ]
    for _, _, probs in scans:
        probs[::7] = np.nan
    whole = VoxelMap(1.0, C, method)
    windowed = VoxelMap(1.0, C, method)
    popped = []
    for points, origin, probs in scans:
        whole.integrate(points, origin, probs)
        windowed.integrate(points, origin, probs)
        popped.append(windowed.pop_far(origin, 15.0))
    assert sum(len(p) for p in popped) > 0
    parts = [*popped, windowed.state()]  # in the order measured
    merged = fusion.merge_states(
        method,
        np.concatenate([p.keys for p in parts]),
        hits=np.concatenate([p.hits for p in parts]),
        ranges=np.concatenate([p.range for p in parts]),
        conf=np.concatenate([p.conf for p in parts]),
        count=np.concatenate([p.count for p in parts]) if method == "average" else None,
    )
    ref = whole.state()
    order = np.argsort(ref.keys)
    np.testing.assert_array_equal(merged[0], ref.keys[order])
    np.testing.assert_array_equal(merged[1], ref.hits[order])
    got = fusion.finalize(method, merged[2], merged[3], num_classes=C)
    want = fusion.finalize(method, ref.range[order], ref.conf[order], num_classes=C)
    seen = want[1] >= 0
    np.testing.assert_array_equal(got[1] >= 0, seen)  # measured at all: counts, exact
    np.testing.assert_array_equal(merged[2], ref.range[order])
    if method in ("range", "vote"):
        # The closest measurement is kept (the first of equal centimetres, as the kernel),
        # or whole votes are counted: the merged state is the unflushed one exactly, and so
        # is every class (a tie of votes, 3 % of the voxels here, broken alike).
        np.testing.assert_array_equal(merged[3], ref.conf[order])
        np.testing.assert_array_equal(got[1], want[1])
    else:
        # Sums in another order: equal within rounding, and so the class wherever the two
        # best classes are not within twice the tolerance of each other.
        np.testing.assert_allclose(got[0], want[0], atol=1e-4)
        assert_argmax_equal(got[1][seen], want[0][seen], axis=1, tol=1e-4)


@pytest.mark.parametrize("method", ["range", "bayes"])
def test_max_range_keeps_the_hit_and_drops_the_class(method: str) -> None:
    """Beyond ``max_range`` a point is geometry only.

    A far point classed as the skipped class (water) is still left out.
    """
    vmap = VoxelMap(0.2, C, method)
    points = np.array([[3.05, 0.05, 0.05], [9.05, 0.05, 0.05], [12.05, 0.05, 0.05]])
    probs = np.stack([onehot(OBST), onehot(VEG), onehot(4)])
    skipped = vmap.integrate(points, np.zeros(3), probs, skip_class=4, max_range=5.0)
    assert skipped == 1
    s, _, cls, rng = final(vmap)
    order = np.argsort(unpack_keys(s.keys)[:, 0])
    assert s.hits[order].tolist() == [1, 1]
    assert cls[order].tolist() == [OBST, -1]
    assert np.isnan(rng[order][1]) and rng[order][0] == pytest.approx(3.05, abs=1e-3)
    # Without the limit the far point is classed.
    plain = VoxelMap(0.2, C, method)
    plain.integrate(points[:2], np.zeros(3), probs[:2])
    assert sorted(final(plain)[2].tolist()) == sorted([OBST, VEG])
