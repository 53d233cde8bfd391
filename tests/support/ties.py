"""Compare discrete decisions taken from floating-point values only where they are not ties.

Two computations of the same values by different code (another library, another kernel,
float16 against float32, ONNX Runtime against torch, a batch against one image) agree only
within a tolerance. A decision taken from them (an argmax, a value against a threshold) is
then decided by rounding wherever the values are closer to the decision's edge than that
tolerance, and rounding differs between CPUs, BLAS kernels and thread counts.

So a test that has shown ``|got - expected| <= tol`` compares the decisions only where the
tolerance decides them:

- an argmax, where ``expected``'s largest value exceeds its second-largest by more than
  ``2 * tol`` (then ``got``'s largest is at the same place: it is at least ``top - tol``,
  every other value at most ``second + tol``);
- a value against a threshold, where ``expected`` is farther than ``tol`` from it;

and it bounds the share of such near-ties, so that a test whose inputs are all ties cannot
pass by comparing nothing. Both failure messages give the counts.
"""

from __future__ import annotations

import numpy as np


def top_two_margin(scores: np.ndarray, *, axis: int) -> np.ndarray:
    """The largest value along ``axis`` minus the second-largest (inf with one value)."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.shape[axis] < 2:
        return np.full(np.delete(scores.shape, axis), np.inf)
    top_two = -np.partition(-scores, 1, axis=axis)
    return np.take(top_two, 0, axis=axis) - np.take(top_two, 1, axis=axis)


def decisive(scores: np.ndarray, *, axis: int, margin: float) -> np.ndarray:
    """Where the largest value along ``axis`` exceeds the second-largest by more than ``margin``.

    A bool mask of ``scores``'s shape without ``axis``.
    """
    return top_two_margin(scores, axis=axis) > margin


def _decisions(got: np.ndarray, expected_shape: tuple[int, ...], axis: int) -> np.ndarray:
    """``got``'s argmax along ``axis``, or ``got`` itself when it is already the class index."""
    got = np.asarray(got)
    if got.shape == expected_shape:
        return got.argmax(axis=axis)
    decided = tuple(np.delete(expected_shape, axis))
    if got.shape != decided or not np.issubdtype(got.dtype, np.integer):
        raise AssertionError(
            f"got has shape {got.shape} ({got.dtype}): neither the scores' {expected_shape} "
            f"nor integer class indices of shape {decided}"
        )
    return got


def _check_tie_share(ties: int, total: int, max_tie_share: float, what: str) -> None:
    share = ties / total if total else 1.0
    assert share <= max_tie_share, (
        f"{ties} of {total} positions ({share:.2%}) are near-ties ({what}) and were not "
        f"compared: more than max_tie_share {max_tie_share:.2%}, the check would prove little"
    )


def assert_argmax_equal(
    got: np.ndarray,
    expected: np.ndarray,
    *,
    axis: int,
    tol: float,
    max_tie_share: float = 0.01,
) -> None:
    """Assert ``argmax(got) == argmax(expected)`` along ``axis`` wherever that is decided.

    Args:
        got: scores of ``expected``'s shape, or the class indices already taken from them
            (integers, ``expected``'s shape without ``axis``).
        expected: the reference scores.
        axis: the class axis.
        tol: the tolerance ``got``'s scores were shown to agree with ``expected`` within;
            positions whose top-two margin in ``expected`` is at most ``2 * tol`` are
            near-ties and not compared.
        max_tie_share: the largest share of near-ties allowed.
    """
    expected = np.asarray(expected)
    picks = _decisions(got, expected.shape, axis)
    compared = decisive(expected, axis=axis, margin=2 * tol)
    wrong = compared & (picks != expected.argmax(axis=axis))
    total, ties = compared.size, int(compared.size - compared.sum())
    if wrong.any():
        first = tuple(int(i) for i in np.argwhere(wrong)[0])
        want = int(expected.argmax(axis=axis)[first])
        raise AssertionError(
            f"argmax differs at {int(wrong.sum())} of {total - ties} decisive positions "
            f"(top-two margin > 2 * tol = {2 * tol:g}; {ties} near-ties not compared); first "
            f"at {first}: got {int(picks[first])}, expected {want}"
        )
    _check_tie_share(ties, total, max_tie_share, f"top-two margin <= 2 * tol = {2 * tol:g}")


def assert_threshold_equal(
    got: np.ndarray,
    expected: np.ndarray,
    *,
    threshold: float,
    tol: float,
    max_tie_share: float = 0.01,
) -> None:
    """Assert ``got >= threshold`` equals ``expected >= threshold`` wherever that is decided.

    Args:
        got: values of ``expected``'s shape, or the bool decisions already taken from them.
        expected: the reference values.
        threshold: the decision's edge (a value at it is above).
        tol: the tolerance ``got``'s values were shown to agree with ``expected`` within;
            positions of ``expected`` within ``tol`` of ``threshold`` are near-ties and not
            compared.
        max_tie_share: the largest share of near-ties allowed.
    """
    expected = np.asarray(expected)
    got = np.asarray(got)
    if got.shape != expected.shape:
        raise AssertionError(f"got has shape {got.shape}, expected {expected.shape}")
    above = got if got.dtype == bool else got >= threshold
    compared = np.abs(expected.astype(np.float64) - threshold) > tol
    wrong = compared & (above != (expected >= threshold))
    total, ties = compared.size, int(compared.size - compared.sum())
    if wrong.any():
        first = tuple(int(i) for i in np.argwhere(wrong)[0])
        raise AssertionError(
            f"the decision '>= {threshold:g}' differs at {int(wrong.sum())} of {total - ties} "
            f"decisive positions (farther than tol = {tol:g} from it; {ties} near-ties not "
            f"compared); first at {first}: got {bool(above[first])}, expected value "
            f"{float(expected[first]):g}"
        )
    _check_tie_share(ties, total, max_tie_share, f"within tol = {tol:g} of {threshold:g}")


def decisive_thresholded(
    scores: np.ndarray, *, axis: int, threshold: float, tol: float
) -> np.ndarray:
    """Where the class under a confidence rule is decided by values known within ``tol``.

    The rule: the argmax along ``axis``, or none where the largest value is below
    ``threshold``. Decided where the largest value is farther than ``tol`` from the threshold
    and, above it, the two largest are more than ``2 * tol`` apart. A bool mask of
    ``scores``'s shape without ``axis``.
    """
    best = np.max(np.asarray(scores, dtype=np.float64), axis=axis)
    away = np.abs(best - threshold) > tol
    return away & ((best < threshold) | decisive(scores, axis=axis, margin=2 * tol))
