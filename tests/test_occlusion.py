"""What a camera can see: the occlusion test of LiDAR points, and water along camera rays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from fewshot_seg.mapping.projection import OCCLUSION_MARGIN_M, OCCLUSION_MARGIN_REL, visible
from fewshot_seg.mapping.water import Plane


def test_a_nearer_point_beside_it_on_the_same_row_hides_a_point():
    size = (40, 20)
    # A bush at 10 m in columns 10..20 of row 8 (every other column: its gaps); rock points
    # at 12.5 m in the gaps on that row and the row below (the ring's nearer points rise in
    # the image); one 10 columns away and one two rows below, out of every bush window.
    bush_cols = np.arange(10, 21, 2)
    rows = np.r_[np.full(len(bush_cols), 8), 8, 9, 8, 10]
    cols = np.r_[bush_cols, 13, 17, 30, 15]
    depth = np.r_[np.full(len(bush_cols), 10.0), 12.5, 12.5, 12.5, 12.5]
    seen = visible(rows, cols, depth, size=size)
    n = len(bush_cols)
    assert seen[:n].all()  # the bush itself
    assert not seen[n] and not seen[n + 1]  # behind it
    assert seen[n + 2] and seen[n + 3]  # nothing in front of them
    # A nearer point in the row below hides nothing (that is where open ground lies).
    assert visible(np.r_[9, 8], np.r_[15, 15], np.r_[5.0, 12.0], size=size).all()


def test_open_ground_is_not_hidden_by_its_nearer_neighbours():
    """Ground seen from 1.5 m: each row down is nearer, by less than the margin."""
    size = (60, 60)
    height = 1.5
    distance = np.linspace(3.0, 15.0, 40)
    # rows of a 60-pixel tall image with 1.45 px per degree below the horizon at row 10
    rows = (10 + np.degrees(np.arctan(height / distance)) * 1.45).round().astype(int)
    cols = np.full(len(rows), 30)
    assert visible(rows, cols, distance, size=size).all()
    # ... while a point a metre past the margin behind its neighbour is hidden.
    deeper = distance[-1] + OCCLUSION_MARGIN_M + OCCLUSION_MARGIN_REL * distance[-1] + 1.0
    seen = visible(np.r_[rows, rows[-1]], np.r_[cols, 31], np.r_[distance, deeper], size=size)
    assert not seen[-1]


def test_rays_meet_the_plane_by_hand():
    plane = Plane(normal=np.array([0.0, 0.0, 1.0]), offset=-1.0)  # z = -1
    origin = np.array([0.0, 0.0, 1.0])
    points = np.array([[2.0, 0.0, 0.0], [1.0, 1.0, -1.5], [1.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    hits, t = plane.along_rays(origin, points)
    np.testing.assert_allclose(hits[0], [4.0, 0.0, -1.0])  # twice as far as the point
    assert t[0] == pytest.approx(2.0)
    np.testing.assert_allclose(hits[1], [0.8, 0.8, -1.0])  # the noisy point was below
    assert t[1] == pytest.approx(0.8)
    assert np.isinf(t[2])  # parallel to the plane
    assert t[3] < 0  # pointing away from it


@pytest.mark.slow
def test_the_rock_takes_no_class_before_the_camera_shows_it(popup_log: Path, tmp_path: Path):
    """The popup rock behind its bush: without the test, far views label it vegetation."""
    from fewshot_seg.mapping.build_map import MapOptions, build_map

    scenario = yaml.safe_load((popup_log / "scenario.yaml").read_text())
    rock = np.asarray(scenario["hazard"]["close_voxels"], np.int64)[:, :3]
    first_seen = int(np.flatnonzero(np.asarray(scenario["hazard"]["visible_pixels"]) > 0)[0])
    classed_before = {}
    for occlusion in (True, False):
        history = {}

        def observe(scan, stamp, vmap, history=history):
            history[scan] = vmap.classes_of(rock)

        options = MapOptions(occlusion=occlusion, semantic_range=15.0)
        build_map(popup_log, tmp_path / str(occlusion), options, observer=observe)
        before = history[max(s for s in history if s < first_seen)]
        classed_before[occlusion] = float((before >= 0).mean())
        meta = yaml.safe_load((tmp_path / str(occlusion) / "map.yaml").read_text())
        assert meta["occlusion"] is occlusion
    # Through the bush the LiDAR reaches the rock long before the camera sees it.
    assert classed_before[False] > 0.3
    assert classed_before[True] < 0.5 * classed_before[False]


def test_the_compiled_occlusion_test_equals_visible() -> None:
    """``CameraProjector``'s compiled pass keeps exactly the points ``visible`` keeps."""
    from fewshot_seg.core.parallel import compiled_call
    from fewshot_seg.mapping.projection import _seen_unmeasured, visible

    rng = np.random.default_rng(5)
    width, height, m = 64, 40, 6000
    rows = rng.integers(0, height, m)
    cols = rng.integers(0, width, m)
    # Depths on a few levels, so that margins are met exactly as well as by far.
    depth = rng.choice([2.0, 2.3, 2.5, 5.0, 5.75, 9.0, 30.0], m) + rng.normal(0, 0.01, m)
    depth[::5] = np.round(depth[::5])
    index = rng.permutation(m * 2)[:m]
    measured = rng.random(m * 2) < 0.3
    want = visible(rows, cols, depth, size=(width, height)) & ~measured[index]
    got = compiled_call(_seen_unmeasured, index, rows, cols, depth, measured, width, height, True)
    assert 0.2 < want.mean() < 0.8
    np.testing.assert_array_equal(got, want)
    plain = compiled_call(
        _seen_unmeasured, index, rows, cols, depth, measured, width, height, False
    )
    np.testing.assert_array_equal(plain, ~measured[index])
