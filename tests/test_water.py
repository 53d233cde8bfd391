"""The stereo water plane fit (`fewshot_seg.mapping.water`).

scikit-image's RANSAC with our plane model (the map-level water tests are in
test_mapping.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.mapping.water import PlaneModel, fit_plane_ransac


def tilted_water(count: int = 3000, spray: int = 1500, seed: int = 0):
    """(points, true unit normal, true offset, is_water).

    A plane with 5 mm noise and spray points 0.2-1 m above or below it.
    """
    rng = np.random.default_rng(seed)
    normal = np.array([0.05, -0.03, 1.0]) / np.linalg.norm([0.05, -0.03, 1.0])
    offset = 0.7
    xy = rng.uniform(-10, 10, (count + spray, 2))
    z = (offset - xy @ normal[:2]) / normal[2]
    z[:count] += rng.normal(0, 0.005, count)
    z[count:] += rng.choice([-1, 1], spray) * rng.uniform(0.2, 1.0, spray) / normal[2]
    is_water = np.arange(count + spray) < count
    order = rng.permutation(count + spray)
    return np.column_stack([xy, z])[order], normal, offset, is_water[order]


def test_plane_and_inliers_through_outliers():
    points, normal, offset, is_water = tilted_water()
    plane, inliers = fit_plane_ransac(points, threshold=0.05)
    assert np.degrees(np.arccos(plane.normal @ normal)) < 0.05
    assert abs(plane.offset - offset) < 0.002
    assert plane.normal[2] > 0  # pointing up
    np.testing.assert_array_equal(inliers, is_water)  # the spray is >= 0.2 m away


def test_scoring_on_a_sample_still_labels_every_point():
    points, normal, _, is_water = tilted_water(count=30000, spray=10000, seed=1)
    plane, inliers = fit_plane_ransac(points, max_score_points=2000)
    assert inliers.shape == (40000,)
    np.testing.assert_array_equal(inliers, is_water)
    assert np.degrees(np.arccos(plane.normal @ normal)) < 0.05


def test_fit_is_deterministic_per_seed_and_input_is_kept():
    points, *_ = tilted_water(seed=2)
    before = points.copy()
    first, second = fit_plane_ransac(points, seed=5), fit_plane_ransac(points, seed=5)
    np.testing.assert_array_equal(first[0].normal, second[0].normal)
    np.testing.assert_array_equal(first[1], second[1])
    np.testing.assert_array_equal(points, before)


@pytest.mark.parametrize(
    "points",
    [
        np.zeros((0, 3)),
        np.zeros((2, 3)),
        np.repeat([[1.0, 2.0, 3.0]], 10, axis=0),  # one point ten times
        np.outer(np.linspace(0, 5, 50), [1.0, 2.0, 0.5]),  # a line
    ],
    ids=["empty", "two", "one-point", "collinear"],
)
def test_degenerate_points_give_none_without_warnings(points, recwarn):
    assert fit_plane_ransac(points) is None
    assert not recwarn.list


def test_plane_model_fits_by_both_scikit_image_protocols():
    """``from_estimate`` (scikit-image >= 0.26) and ``estimate`` (older) give the same plane.

    Collinear points fail (falsy / False).
    """
    triangle = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    model = PlaneModel.from_estimate(triangle)
    assert model and np.allclose(model.plane.normal, [0, 0, 1])
    old_style = PlaneModel()
    assert not old_style and old_style.estimate(triangle)
    np.testing.assert_allclose(old_style.plane.normal, model.plane.normal)
    np.testing.assert_allclose(model.residuals(np.array([[5.0, 5.0, 1.3]])), [0.3])
    line = np.outer([0.0, 1.0, 2.0], [1.0, 1.0, 1.0])
    assert not PlaneModel.from_estimate(line)
    assert PlaneModel().estimate(line) is False
