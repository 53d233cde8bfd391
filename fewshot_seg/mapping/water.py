"""Water from stereo: a robust plane through stereo points classed as water.

LiDAR returns from water are mirror images and scattered spray, so they never place water
voxels. Stereo points whose pixel is classed water are fitted with one plane by RANSAC
(many hypotheses scored at once with numpy, then a least-squares refit on the inliers), and
the inliers, moved onto the plane, become the water voxels: the surface over the extent the
cameras saw.

Hand-written rather than ``skimage.measure.ransac``: scikit-image has no plane model and its
loop scores one hypothesis per Python iteration; Open3D's ``segment_plane`` would make Open3D
a runtime dependency.
"""

from __future__ import annotations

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


def _fit_least_squares(points: np.ndarray) -> Plane:
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    if normal[2] < 0:
        normal = -normal
    return Plane(normal, float(normal @ centroid))


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float = 0.05,
    hypotheses: int = 256,
    max_score_points: int = 20000,
    seed: int = 0,
) -> tuple[Plane, np.ndarray] | None:
    """Fit a plane robustly.

    Args:
        points: (N, 3) float points (m), N >= 3.
        threshold: inlier distance (m).
        hypotheses: random 3-point hypotheses, all scored in one pass.
        max_score_points: hypotheses are scored on at most this many points (a seeded sample).
        seed: random seed (the fit is deterministic for a given input).

    Returns:
        ``(plane, inliers)`` with ``inliers`` an (N,) bool mask, or None when fewer than three
        non-collinear points exist.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    sample = points
    if len(points) > max_score_points:
        sample = points[rng.choice(len(points), max_score_points, replace=False)]
    triples = sample[rng.integers(0, len(sample), size=(hypotheses, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-9
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = np.einsum("hk,hk->h", normals, triples[good, 0])
    scores = (np.abs(sample @ normals.T - offsets[None, :]) < threshold).sum(axis=0)
    best = int(np.argmax(scores))
    inliers = np.abs(points @ normals[best] - offsets[best]) < threshold
    if inliers.sum() < 3:
        return None
    plane = _fit_least_squares(points[inliers])
    inliers = np.abs(plane.distance(points)) < threshold
    return plane, inliers
