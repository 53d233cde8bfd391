"""tests/support/ties.py: decisions compared only where the tolerance decides them."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.ties import assert_argmax_equal, assert_threshold_equal, decisive, top_two_margin


def scores() -> np.ndarray:
    """(2, 3, 4, 5) scores with classes on axis 1: one exact tie, one near-tie, 38 decisive."""
    rng = np.random.default_rng(0)
    values = rng.normal(size=(2, 3, 4, 5))
    values[:, 0] += 2 * (values.max(1) - values[:, 0]) + 0.01  # class 0 best by > 0.01
    values[0, 1, 0, 0] = values[0, 0, 0, 0]  # an exact tie
    values[1, 2, 3, 4] = values[1, 0, 3, 4] - 1e-5  # a near-tie
    return values


def test_margin_and_decisive_mask():
    values = scores()
    margin = top_two_margin(values, axis=1)
    assert margin.shape == (2, 4, 5)
    assert margin[0, 0, 0] == 0 and margin[1, 3, 4] == pytest.approx(1e-5)
    np.testing.assert_allclose(margin, np.diff(np.sort(values, axis=1)[:, -2:], axis=1)[:, 0])
    assert decisive(values, axis=1, margin=1e-3).sum() == 38
    assert decisive(values, axis=-3, margin=0).sum() == 39
    assert top_two_margin(np.ones((3, 1)), axis=1).tolist() == [np.inf] * 3


def test_argmax_compared_only_where_decisive():
    values = scores()
    tol = 1e-4
    flipped = values.copy()
    flipped[1, 2, 3, 4] += 2e-5  # the near-tie flips within tol: rounding, not compared
    assert flipped.argmax(1)[1, 3, 4] != values.argmax(1)[1, 3, 4]
    assert_argmax_equal(flipped, values, axis=1, tol=tol, max_tie_share=0.05)
    assert_argmax_equal(flipped.argmax(1), values, axis=1, tol=tol, max_tie_share=0.05)


def test_a_changed_decisive_argmax_fails_with_the_counts():
    values = scores()
    changed = values.copy()
    changed[0, 2, 1, 1] = changed[0, 0, 1, 1] + 1.0  # beyond any tolerance
    message = r"argmax differs at 1 of 38 decisive positions .* 2 near-ties .* first at \(0, 1, 1\)"
    with pytest.raises(AssertionError, match=message):
        assert_argmax_equal(changed, values, axis=1, tol=1e-4, max_tie_share=0.05)
    with pytest.raises(AssertionError, match="got 2, expected 0"):
        assert_argmax_equal(changed.argmax(1), values, axis=1, tol=1e-4, max_tie_share=0.05)


def test_inputs_of_ties_cannot_pass_by_comparing_nothing():
    values = scores()
    # 2 of 40 pixels (5 %) are near-ties: above the default share.
    with pytest.raises(AssertionError, match=r"2 of 40 positions \(5.00%\) are near-ties"):
        assert_argmax_equal(values, values, axis=1, tol=1e-4)
    flat = np.zeros((4, 10))
    with pytest.raises(AssertionError, match="10 of 10"):
        assert_argmax_equal(flat.argmax(0) + 1, flat.T, axis=1, tol=1e-3, max_tie_share=0.5)


def test_decisions_of_the_wrong_shape_are_refused():
    values = scores()
    with pytest.raises(AssertionError, match="neither the scores"):
        assert_argmax_equal(values[:, :2], values, axis=1, tol=1e-4, max_tie_share=0.05)
    with pytest.raises(AssertionError, match="neither the scores"):  # floats, not class indices
        assert_argmax_equal(values.max(1), values, axis=1, tol=1e-4, max_tie_share=0.05)


def test_threshold_compared_only_away_from_the_edge():
    expected = np.linspace(0, 1, 101)  # 0.50 is at the edge
    got = expected + 2e-4
    got[50] = 0.5 - 2e-4  # the value at the edge, moved within tol: not compared
    assert_threshold_equal(got, expected, threshold=0.5, tol=3e-4)
    assert_threshold_equal(got >= 0.5, expected, threshold=0.5, tol=3e-4)
    got[60] = 0.4  # a decisive value on the other side of the edge
    with pytest.raises(AssertionError, match=r"differs at 1 of 100 decisive .* first at \(60,\)"):
        assert_threshold_equal(got, expected, threshold=0.5, tol=3e-4)
    with pytest.raises(AssertionError, match="near-ties"):  # 0.45 to 0.55: 11 of 101
        assert_threshold_equal(expected, expected, threshold=0.5, tol=0.05)
