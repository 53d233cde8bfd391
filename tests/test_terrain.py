"""The drive's terrain and the surface rule (docs/mapping.md, "Surface classes").

The scenes are built by hand: ground planes at known slopes, a boulder as a LiDAR sees it
(its front face only), and the case the rule exists for, a scan in which the boulder hides
the ground beside it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.mapping.terrain import MAX_SLOPE_DEG, SurfaceRule, TerrainMap

GROUND, GRASS, VEGETATION, OBSTACLE, WATER, SKY = range(6)


def _plane(rng: np.random.Generator, slope_deg: float, n: int = 20_000) -> np.ndarray:
    """(n, 3) returns on a plane rising at ``slope_deg`` along x, 1.5 cm range noise."""
    xy = rng.uniform(-10, 10, (n, 2))
    z = np.tan(np.radians(slope_deg)) * xy[:, 0] + rng.normal(0, 0.015, n)
    return np.c_[xy, z]


def _boulder_face(rng: np.random.Generator, n: int = 2000) -> np.ndarray:
    """(n, 3) returns on the half of a 1.3 m boulder at x = 5 m that faces the origin."""
    centre, radius = np.array([5.0, 0.0, 0.65]), 0.65
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    direction[:, 0] = -np.abs(direction[:, 0])  # the face towards the vehicle
    points = centre + radius * direction
    return points[points[:, 2] > 0.02]


def _ground_around(rng: np.random.Generator) -> np.ndarray:
    """(n, 3) flat ground returns around the boulder, seen from the side earlier in the drive."""
    ground = np.c_[rng.uniform(0, 10, (20_000, 2)) - [0, 5], rng.normal(0, 0.015, 20_000)]
    inside = np.hypot(ground[:, 0] - 5.0, ground[:, 1]) < 0.65
    return ground[~inside]


@pytest.mark.parametrize("slope_deg", [0.0, 15.0, 25.0, 29.0])
def test_ground_below_the_steepest_slope_is_never_above_the_terrain(slope_deg: float) -> None:
    rng = np.random.default_rng(int(slope_deg))
    ground = _plane(rng, slope_deg)
    terrain = TerrainMap()
    terrain.update(ground, np.zeros(3))
    # Noise of 1.5 cm on two returns: a few centimetres at most above the cone.
    assert terrain.heights(ground).max() < 0.1


def test_ground_steeper_than_the_filter_allows_is_above_it() -> None:
    """The negative control of the slope bound: at 45° the cone no longer covers the ground."""
    rng = np.random.default_rng(1)
    ground = _plane(rng, 45.0)
    terrain = TerrainMap()
    terrain.update(ground, np.zeros(3))
    assert MAX_SLOPE_DEG < 45.0
    assert (terrain.heights(ground) > 0.3).mean() > 0.05


def test_the_boulder_stands_above_the_ground_the_drive_saw_beside_it() -> None:
    rng = np.random.default_rng(2)
    face, ground = _boulder_face(rng), _ground_around(rng)
    drive = TerrainMap()
    drive.update(ground, np.zeros(3))  # an earlier scan: the ground beside the boulder
    drive.update(face, np.zeros(3))  # this scan: only the boulder's face
    high = face[:, 2] > 0.6
    assert (drive.heights(face[high]) > 0.3).mean() > 0.9
    assert (drive.heights(ground) <= 0.3).all()
    # The same scan alone knows no ground beside the boulder: its own lowest returns are
    # the face's, so most of the face is not above them. Hence a terrain of the whole drive.
    alone = TerrainMap()
    alone.update(face, np.zeros(3))
    assert (alone.heights(face[high]) > 0.3).mean() < (drive.heights(face[high]) > 0.3).mean()


def _kept(terrain: TerrainMap) -> np.ndarray:
    """(M, 3) the lowest returns the terrain holds."""
    cells = terrain.grid.reshape(-1, 3)
    return cells[~np.isnan(cells[:, 2])]


def test_columns_far_from_the_vehicle_are_forgotten() -> None:
    terrain = TerrainMap(keep=20.0)
    terrain.update(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]), np.zeros(3))
    assert len(_kept(terrain)) == 2
    terrain.update(np.array([[30.0, 0.0, 0.0]]), np.array([30.0, 0.0, 0.0]))
    np.testing.assert_array_equal(_kept(terrain), [[30.0, 0.0, 0.0]])
    # Within the square the vehicle has left only partly, a column is kept.
    terrain.update(np.array([[33.0, 0.0, 1.0]]), np.array([36.0, 0.0, 0.0]))
    assert len(_kept(terrain)) == 2
    assert terrain.heights(np.array([[30.2, 0.0, 1.0]]))[0] > 0.5


def test_the_lowest_return_of_a_column_is_kept_over_scans() -> None:
    terrain = TerrainMap()
    terrain.update(np.array([[0.1, 0.1, 0.5], [0.2, 0.2, 0.3]]), np.zeros(3))
    terrain.update(np.array([[0.3, 0.3, 0.4], [0.4, 0.1, -0.2]]), np.zeros(3))
    terrain.update(np.array([[0.1, 0.4, 0.0]]), np.zeros(3))
    np.testing.assert_array_equal(_kept(terrain), [[0.4, 0.1, -0.2]])


def _probs(rows: list[list[float]]) -> np.ndarray:
    return np.asarray(rows, dtype=np.float32)


def test_the_rule_takes_ground_and_water_from_the_boulder_and_leaves_the_ground() -> None:
    rng = np.random.default_rng(3)
    face, ground = _boulder_face(rng), _ground_around(rng)
    surface = load_ontology("offroad6").surface_classes
    np.testing.assert_array_equal(surface, [True, False, False, False, True, False])
    rule = SurfaceRule(surface, height=0.3)
    rule.observe(ground, np.zeros(3))
    high = face[face[:, 2] > 0.9][:3]
    points = np.concatenate([high, ground[:2]])
    probs = _probs(
        [
            [0.6, 0.0, 0.1, 0.3, 0.0, 0.0],  # boulder called ground: obstacle is next
            [0.1, 0.0, 0.2, 0.1, 0.6, 0.0],  # boulder called water: vegetation is next
            [0.5, 0.0, 0.0, 0.0, 0.5, 0.0],  # boulder with nothing but surface classes
            [0.7, 0.1, 0.1, 0.1, 0.0, 0.0],  # ground: kept as it is
            [np.nan] * 6,  # no camera saw it: stays unmeasured
        ]
    )
    before = probs.copy()
    assert rule.apply(probs, points, np.zeros(3)) == 3
    np.testing.assert_allclose(probs[0], [0, 0, 0.25, 0.75, 0, 0], atol=1e-6)
    np.testing.assert_allclose(probs[1], [0, 0, 2 / 3, 1 / 3, 0, 0], atol=1e-6)
    assert np.isnan(probs[2]).all()  # a hit without a class
    np.testing.assert_array_equal(probs[3], before[3])
    assert np.isnan(probs[4]).all()


def test_the_rule_looks_only_within_its_reach() -> None:
    rng = np.random.default_rng(4)
    face, ground = _boulder_face(rng), _ground_around(rng)
    points = face[face[:, 2] > 0.9][:1]
    probs = _probs([[0.6, 0.0, 0.1, 0.3, 0.0, 0.0]])
    far = SurfaceRule(load_ontology("offroad6").surface_classes, height=0.3, reach=2.0)
    far.observe(ground, np.zeros(3))
    assert far.apply(probs, points, np.zeros(3)) == 0  # the boulder is 4.4 m away
    assert probs[0, GROUND] == pytest.approx(0.6)


def test_no_rule_without_a_height_or_surface_classes() -> None:
    surface = load_ontology("offroad6").surface_classes
    assert SurfaceRule.of(surface, None, 15.0) is None
    assert SurfaceRule.of(np.zeros(6, bool), 0.3, 15.0) is None
    rule = SurfaceRule.of(surface, 0.3, 15.0)
    assert rule is not None and rule.height == 0.3 and rule.reach == 15.0


def test_the_map_records_the_rule_and_map_eval_rebuilds_it(popup_log: Path, tmp_path: Path):
    """map.yaml holds surface_height, and map-eval's rebuild of the same fusion is the map."""
    from fewshot_seg.formats.map_folder import read_voxels
    from fewshot_seg.mapping.build_map import MapOptions, build_map
    from fewshot_seg.mapping.map_voxels import rebuild_map

    columns = ["ix", "iy", "iz", "class"]
    for height in (0.3, None):
        out = tmp_path / f"map_{height}"
        build_map(popup_log, out, MapOptions(surface_height=height, semantic_range=15.0))
        meta = yaml.safe_load((out / "map.yaml").read_text())
        assert meta["surface_height"] == height
        assert (meta["points"]["surface_class_above_terrain"] > 0) == (height is not None)
        made = read_voxels(out, columns=columns).reset_index(drop=True)
        rebuilt = rebuild_map(popup_log, meta, method="range").reset_index(drop=True)
        assert made.equals(rebuilt), json.dumps(meta["points"])
