"""Water from stereo: a robust plane through stereo points classed as water.

LiDAR returns from water are mirror images and scattered spray, so they never place water
voxels. Stereo points whose pixel is classed water are fitted with one plane by RANSAC
(``skimage.measure.ransac`` with :class:`PlaneModel`: 3-point hypotheses scored on a seeded
sample of the points, then a least-squares refit on the inliers of all points), and the
inliers, moved onto the plane, become the water voxels: the surface over the extent the
cameras saw.

scikit-image's loop scores one hypothesis per Python iteration, but each pass over the
10,000-point sample stays in the cache, where the one-pass numpy scorer this replaced built a
(20,000, 256) distance matrix: ``benchmarks/bench_skimage.py`` measures the same planes and
inliers (planes 0.003 degrees apart, at most 55 of 200,000 inliers differ) in 0.08-1.1x its
time. Open3D's ``segment_plane`` would make Open3D a runtime dependency.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Plane:
    """The plane n . x = d (n unit length, pointing up: n_z >= 0), in world coordinates."""

    normal: np.ndarray
    offset: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (N, 3) points above the plane."""
        return points @ self.normal - self.offset

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points moved along the normal onto the plane."""
        return points - self.distance(points)[:, None] * self.normal[None, :]

    def along_rays(self, origin: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the rays from ``origin`` through ``points`` meet the plane.

        Args:
            origin: (3,) the rays' common start (a camera centre, m).
            points: (N, 3) a point on each ray (m).

        Returns:
            ``(hits, t)``: (N, 3) intersections and (N,) their ray parameter (``origin +
            t (point - origin)``: 1 at the point itself); t is inf for a ray parallel to
            the plane and negative for one meeting it behind the origin.
        """
        direction = points - origin[None, :]
        along = direction @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(along != 0, (self.offset - origin @ self.normal) / along, np.inf)
        hits = origin[None, :] + np.where(np.isfinite(t), t, 0.0)[:, None] * direction
        return hits, t


def _fit_least_squares(points: np.ndarray) -> Plane | None:
    """The least-squares plane of (N, 3) points (N >= 3), None when they are collinear.

    Nearly collinear counts: the second singular value below 1e-9 m (times the spread, when
    larger).
    """
    centroid = points.mean(axis=0)
    _, singular, vt = np.linalg.svd(points - centroid, full_matrices=False)
    if len(singular) < 2 or singular[1] <= 1e-9 * max(1.0, float(singular[0])):
        return None
    normal = vt[-1]
    if normal[2] < 0:
        normal = -normal
    return Plane(normal, float(normal @ centroid))


class PlaneModel:
    """A plane as ``skimage.measure.ransac`` takes a model.

    Fitted by least squares (three points give the plane through them); residuals are
    distances in metres.

    scikit-image >= 0.26 calls :meth:`from_estimate`; older releases build ``PlaneModel()``
    and call :meth:`estimate`. A failed fit is falsy, which is how both skip a hypothesis.
    """

    def __init__(self, plane: Plane | None = None) -> None:
        self.plane = plane

    def __bool__(self) -> bool:
        return self.plane is not None

    @classmethod
    def from_estimate(cls, points: np.ndarray) -> PlaneModel:
        """The model fitted to (N, 3) float64 points; falsy when they are collinear."""
        return cls(_fit_least_squares(points))

    def estimate(self, points: np.ndarray) -> bool:
        """Fit in place (scikit-image < 0.26); False when the points are collinear."""
        self.plane = _fit_least_squares(points)
        return self.plane is not None

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """(N,) float64 absolute distances (m) of (N, 3) points to the plane."""
        assert self.plane is not None, "scikit-image scores only a fitted (truthy) model"
        return np.abs(self.plane.distance(points))


def fit_plane_ransac(
    points: np.ndarray,
    *,
    threshold: float = 0.05,
    hypotheses: int = 256,
    max_score_points: int = 10000,
    seed: int = 0,
) -> tuple[Plane, np.ndarray] | None:
    """Fit a plane robustly.

    Args:
        points: (N, 3) float points (m).
        threshold: inlier distance (m).
        hypotheses: random 3-point hypotheses (``max_trials``; all are tried: the fit runs
            once per map, so there is no early stop).
        max_score_points: hypotheses are scored on at most this many points (a seeded
            sample). scikit-image takes a dot product of the residuals per hypothesis, which
            OpenBLAS (numpy's wheels) spreads over threads above 10,000 elements: on a loaded
            machine each such call can wait for a time slice (measured: 0.6 s instead of
            0.05 s for 256 hypotheses on 20,000 points), so the default stays at 10,000.
        seed: random seed (the fit is deterministic for a given input).

    Returns:
        ``(plane, inliers)`` with ``inliers`` an (N,) bool mask of the points within
        ``threshold`` of the plane refitted on them, or None when fewer than three
        non-collinear points exist or fewer than three lie near the best hypothesis.
    """
    from skimage.measure import ransac  # 0.15 s to import: only where a map has water

    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    sample = points
    if len(points) > max_score_points:
        sample = points[rng.choice(len(points), max_score_points, replace=False)]
    with warnings.catch_warnings():
        # Collinear input: scikit-image warns and returns no model; None says it here.
        warnings.filterwarnings("ignore", message="No inliers found", category=UserWarning)
        model, _ = ransac(
            sample,
            PlaneModel,
            min_samples=3,
            residual_threshold=threshold,
            max_trials=hypotheses,
            rng=rng,
        )
    if not model:
        return None
    # The sample decided the plane; the refit and the inliers use every point.
    inliers = model.residuals(points) < threshold
    plane = _fit_least_squares(points[inliers]) if inliers.sum() >= 3 else None
    if plane is None:
        return None
    return plane, np.abs(plane.distance(points)) < threshold
