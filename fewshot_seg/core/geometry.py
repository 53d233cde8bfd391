"""Rigid transforms, vehicle-pose interpolation and camera projection.

The frames and calibration they serve are those of the robot log (``docs/formats.md``, "The
robot log").

Conventions: 4x4 homogeneous matrices ``T_a_b`` map coordinates in frame ``b`` into frame
``a`` (so ``T_world_vehicle`` is the vehicle's pose in the world); quaternions are
(qx, qy, qz, qw) as in ROS and ``poses.csv``; stamps are int64 nanoseconds; lengths metres.
Cameras use OpenCV axes (x right, y down, z forward) and OpenCV's 5-coefficient
(k1, k2, p1, p2, k3) distortion model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.parallel import compiled_call


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 float64 transform from a (3, 3) rotation matrix and a (3,) translation."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def transform_from_quaternion(quaternion_xyzw: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 float64 transform from a quaternion (qx, qy, qz, qw) and a translation (m)."""
    return make_transform(Rotation.from_quat(quaternion_xyzw).as_matrix(), translation)


def quaternion_from_transform(transform: np.ndarray) -> np.ndarray:
    """(4,) quaternion (qx, qy, qz, qw) of a 4x4 transform's rotation."""
    quaternion: np.ndarray = Rotation.from_matrix(np.asarray(transform)[:3, :3]).as_quat()
    return quaternion


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (transpose of the rotation, no general inverse)."""
    rotation = transform[:3, :3]
    return make_transform(rotation.T, -rotation.T @ transform[:3, 3])


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 3) points through a 4x4 transform; returns (N, 3) float64."""
    points = np.asarray(points, dtype=np.float64)
    moved: np.ndarray = points @ transform[:3, :3].T + transform[:3, 3]
    return moved


def check_rigid(transform: object, where: str, what: str) -> np.ndarray:
    """Validate a 4x4 rigid transform given as nested lists; return it as float64.

    Raises:
        FewshotError: wrong shape, non-finite values, a rotation that is not orthonormal
            with determinant +1, or a last row other than (0, 0, 0, 1).
    """
    try:
        matrix = np.asarray(transform, dtype=np.float64)
    except (TypeError, ValueError):
        raise FewshotError(where, f"{what}: expected a 4x4 matrix of numbers") from None
    if matrix.shape != (4, 4):
        raise FewshotError(where, f"{what}: expected a 4x4 matrix, got shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise FewshotError(where, f"{what}: non-finite values")
    rotation = matrix[:3, :3]
    if (
        not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4)
        or np.linalg.det(rotation) < 0
        or not np.allclose(matrix[3], [0, 0, 0, 1])
    ):
        raise FewshotError(where, f"{what}: not a rigid transform (rotation must be orthonormal)")
    return matrix


@dataclass(frozen=True)
class PoseTrack:
    """The vehicle's pose over time, interpolated linearly (position) and by slerp (rotation).

    Attributes:
        stamps: (N,) int64 ns, strictly increasing.
        translations: (N, 3) float64 positions in the world frame (m).
        quaternions: (N, 4) float64 (qx, qy, qz, qw) orientations, unit length.
    """

    stamps: np.ndarray
    translations: np.ndarray
    quaternions: np.ndarray
    # Derived in __post_init__ (a frozen dataclass: set with object.__setattr__).
    _slerp: Slerp | None = field(init=False, repr=False, compare=False)
    _rotations: Rotation = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Slerp needs at least two key times; a single pose is held constant instead.
        times = self._seconds(self.stamps)
        rotations = Rotation.from_quat(self.quaternions)
        if len(times) >= 2:
            object.__setattr__(self, "_slerp", Slerp(times, rotations))
        else:
            object.__setattr__(self, "_slerp", None)
        object.__setattr__(self, "_rotations", rotations)

    def _seconds(self, stamps: np.ndarray) -> np.ndarray:
        # Relative to the first pose so float64 keeps nanosecond resolution.
        return (np.asarray(stamps, dtype=np.int64) - int(self.stamps[0])) * 1e-9

    def covers(self, stamp: int) -> bool:
        """Whether ``stamp`` (ns) lies within the pose track (no extrapolation)."""
        return int(self.stamps[0]) <= int(stamp) <= int(self.stamps[-1])

    def interpolate(self, stamps: np.ndarray) -> np.ndarray:
        """Poses ``T_world_vehicle`` at ``stamps``.

        Args:
            stamps: (M,) int64 ns, each within ``[stamps[0], stamps[-1]]``.

        Returns:
            (M, 4, 4) float64 transforms.
        """
        stamps = np.atleast_1d(np.asarray(stamps, dtype=np.int64))
        out = np.tile(np.eye(4), (len(stamps), 1, 1))
        if self._slerp is None:
            out[:, :3, :3] = self._rotations.as_matrix()[0]
            out[:, :3, 3] = self.translations[0]
            return out
        times = self._seconds(stamps)
        key_times = self._seconds(self.stamps)
        out[:, :3, :3] = self._slerp(times).as_matrix()
        for axis in range(3):
            out[:, axis, 3] = np.interp(times, key_times, self.translations[:, axis])
        return out

    def at(self, stamp: int) -> np.ndarray:
        """The (4, 4) pose at one stamp (ns); read-only, as it may be shared.

        The lidars of a vehicle scan at the same stamps and several scans use one camera
        frame, so the last poses asked for are kept (slerp costs ~0.3 ms a call).
        """
        cache: dict[int, np.ndarray] = self.__dict__.setdefault("_recent", {})
        pose = cache.get(int(stamp))
        if pose is None:
            pose = self.interpolate(np.array([stamp]))[0]
            pose.flags.writeable = False
            if len(cache) >= 64:
                cache.pop(next(iter(cache)))
            cache[int(stamp)] = pose
        return pose


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with OpenCV distortion, mounted on the vehicle.

    Attributes:
        name: the camera's name in the log.
        width, height: image size in pixels.
        K: (3, 3) float64 intrinsic matrix.
        dist: (5,) float64 distortion (k1, k2, p1, p2, k3).
        T_vehicle_camera: (4, 4) float64 camera pose in the vehicle frame (OpenCV axes).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    T_vehicle_camera: np.ndarray


def project_points(
    points_camera: np.ndarray,
    camera: CameraModel,
    *,
    near: float = 0.1,
    fov_margin: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Project points given in the camera frame to pixel coordinates.

    Points behind the camera or far outside its field of view are removed *before* the
    distortion polynomial is applied: evaluated far from the image, the polynomial turns back
    on itself and would fold such points into the picture.

    Args:
        points_camera: (N, 3) points in the camera frame (m).
        camera: the camera model (K, distortion, image size).
        near: minimum depth z (m) of a projected point.
        fov_margin: how far outside the image (as a fraction of width / height) an
            undistorted projection may fall and still be distorted and tested; barrel
            distortion pulls such points into the image.

    Returns:
        ``(index, uv)``: (M,) int64 indices into ``points_camera`` of the points that land in
        the image, and their (M, 2) float64 pixel coordinates (u right, v down, OpenCV
        convention: pixel centres at integers).
    """
    import cv2

    points_camera = np.asarray(points_camera, dtype=np.float64)
    z = points_camera[:, 2]
    front = np.flatnonzero(z > near)
    p = points_camera[front]
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    u0 = fx * p[:, 0] / p[:, 2] + cx
    v0 = fy * p[:, 1] / p[:, 2] + cy
    mu, mv = fov_margin * camera.width, fov_margin * camera.height
    near_fov = (u0 > -mu) & (u0 < camera.width + mu) & (v0 > -mv) & (v0 < camera.height + mv)
    index = front[near_fov]
    if len(index) == 0:
        return index, np.zeros((0, 2))
    uv, _ = cv2.projectPoints(
        points_camera[index].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.dist
    )
    uv = uv.reshape(-1, 2)
    inside = (
        (uv[:, 0] >= -0.5)
        & (uv[:, 0] < camera.width - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] < camera.height - 0.5)
    )
    return index[inside], uv[inside]


def pixel_indices(
    uv: np.ndarray, *, width: int, height: int, scale_x: float, scale_y: float
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pixel (row, column) of (M, 2) pixel coordinates in an image of another size.

    ``scale_x``/``scale_y`` map camera pixels to the semantics image's pixels (1 when both
    have the camera's size). Returns two (M,) int64 arrays, clipped to the image.
    """
    col = np.floor((uv[:, 0] + 0.5) * scale_x).astype(np.int64)
    row = np.floor((uv[:, 1] + 0.5) * scale_y).astype(np.int64)
    return np.clip(row, 0, height - 1), np.clip(col, 0, width - 1)


@numba.njit(cache=True, nogil=True)
def _project_pixels(
    world: np.ndarray,
    T_camera_world: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    width: int,
    height: int,
    sem_width: int,
    sem_height: int,
    near: float,
    fov_margin: float,
    skip: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    sx, sy = sem_width / width, sem_height / height
    mu, mv = fov_margin * width, fov_margin * height
    n = world.shape[0]
    index = np.empty(n, dtype=np.int64)
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    depth = np.empty(n, dtype=np.float64)
    m = 0
    R = T_camera_world
    # The transform in scalars: stores into the outputs could alias it, so LLVM would
    # reload every entry for every point.
    r00, r01, r02, r03 = R[0, 0], R[0, 1], R[0, 2], R[0, 3]
    r10, r11, r12, r13 = R[1, 0], R[1, 1], R[1, 2], R[1, 3]
    r20, r21, r22, r23 = R[2, 0], R[2, 1], R[2, 2], R[2, 3]
    for i in range(n):
        if skip[i]:
            continue
        x, y, z = world[i, 0], world[i, 1], world[i, 2]
        zc = r20 * x + r21 * y + r22 * z + r23
        if not zc > near:
            continue
        xn = (r00 * x + r01 * y + r02 * z + r03) / zc
        yn = (r10 * x + r11 * y + r12 * z + r13) / zc
        u0 = fx * xn + cx
        v0 = fy * yn + cy
        if not (-mu < u0 < width + mu and -mv < v0 < height + mv):
            continue
        # OpenCV's model, as cv2.projectPoints applies it.
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        u = fx * xd + cx
        v = fy * yd + cy
        if not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
            continue
        index[m] = i
        cols[m] = min(max(np.int64(np.floor((u + 0.5) * sx)), 0), sem_width - 1)
        rows[m] = min(max(np.int64(np.floor((v + 0.5) * sy)), 0), sem_height - 1)
        depth[m] = zc
        m += 1
    return index[:m], rows[:m], cols[:m], depth[:m]


def project_to_pixels(
    world: np.ndarray,
    T_camera_world: np.ndarray,
    camera: CameraModel,
    *,
    sem_size: tuple[int, int] | None = None,
    skip: np.ndarray | None = None,
    near: float = 0.1,
    fov_margin: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compiled equivalent of :func:`project_points` + :func:`pixel_indices` in one pass.

    Args:
        world: (N, 3) float64 points (m) in the frame ``T_camera_world`` maps from.
        T_camera_world: (4, 4) transform into the camera frame.
        camera: the camera model.
        sem_size: (width, height) of the image sampled (default: the camera's).
        skip: (N,) bool, points not to project (already measured by another camera).
        near: minimum depth z (m) of a projected point.
        fov_margin: how far outside the image (as a fraction of width / height) an
            undistorted projection may fall and still be distorted and tested, as in
            :func:`project_points`.

    Returns:
        ``(index, row, col)``: (M,) int64 point indices that land in the image and their
        pixel row / column in the ``sem_size`` image.
    """
    return project_to_pixels_depth(
        world,
        T_camera_world,
        camera,
        sem_size=sem_size,
        skip=skip,
        near=near,
        fov_margin=fov_margin,
    )[:3]


def project_to_pixels_depth(
    world: np.ndarray,
    T_camera_world: np.ndarray,
    camera: CameraModel,
    *,
    sem_size: tuple[int, int] | None = None,
    skip: np.ndarray | None = None,
    near: float = 0.1,
    fov_margin: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project_to_pixels` and the (M,) float64 depth (camera z, m) of each point."""
    width, height = sem_size or (camera.width, camera.height)
    if skip is None:
        skip = np.zeros(len(world), dtype=np.bool_)
    projected: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = compiled_call(
        _project_pixels,
        np.ascontiguousarray(world, dtype=np.float64),
        np.ascontiguousarray(T_camera_world),
        camera.K,
        camera.dist,
        camera.width,
        camera.height,
        width,
        height,
        near,
        fov_margin,
        skip,
    )
    return projected


@numba.njit(cache=True, nogil=True)
def _scan_to_world(scan: np.ndarray, T: np.ndarray) -> np.ndarray:
    n = scan.shape[0]
    out = np.empty((n, 3), dtype=np.float64)
    m = 0
    for i in range(n):
        x, y, z = np.float64(scan[i, 0]), np.float64(scan[i, 1]), np.float64(scan[i, 2])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        if x == 0.0 and y == 0.0 and z == 0.0:  # a no-return (KITTI layout)
            continue
        out[m, 0] = T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]
        out[m, 1] = T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]
        out[m, 2] = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
        m += 1
    return out[:m]


def scan_to_world(scan: np.ndarray, T_world_lidar: np.ndarray) -> np.ndarray:
    """Valid points of an (N, 4) float32 scan moved to the world: (M, 3) float64.

    Zero-range (no-return) and non-finite points are dropped.
    """
    scan, T_world_lidar = np.ascontiguousarray(scan), np.ascontiguousarray(T_world_lidar)
    world: np.ndarray = compiled_call(_scan_to_world, scan, T_world_lidar)
    return world


# float16 bits -> float32 for every one of the 65536 patterns (256 KiB, stays in cache):
# numba has no float16 type, and a table look-up beats decoding the bits.
_HALF_TO_FLOAT = (
    np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float32)
)


@numba.njit(cache=True, nogil=True)
def _sample_half(
    bits: np.ndarray,
    lut: np.ndarray,
    index: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    probs: np.ndarray,
    measured: np.ndarray,
) -> None:
    for k in range(index.shape[0]):
        i = index[k]
        ok = True
        for c in range(bits.shape[0]):
            v = lut[bits[c, rows[k], cols[k]]]
            probs[i, c] = v
            ok = ok and np.isfinite(v)
        measured[i] = ok


@numba.njit(cache=True, nogil=True)
def _sample_float(
    sem: np.ndarray,
    index: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    probs: np.ndarray,
    measured: np.ndarray,
) -> None:
    for k in range(index.shape[0]):
        i = index[k]
        ok = True
        for c in range(sem.shape[0]):
            v = np.float32(sem[c, rows[k], cols[k]])
            probs[i, c] = v
            ok = ok and np.isfinite(v)
        measured[i] = ok


def sample_semantics(
    sem: np.ndarray,
    index: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    probs: np.ndarray,
    measured: np.ndarray,
) -> None:
    """Copy the class probabilities of pixels (rows, cols) of ``sem`` into ``probs[index]``.

    Args:
        sem: (C, H, W) float16 / float32 / float64 probabilities (NaN = no measurement).
        index: (M,) int64 point indices, from :func:`project_to_pixels`.
        rows: (M,) int64 pixel rows of those points.
        cols: (M,) int64 pixel columns of those points.
        probs: (N, C) float32, written in place.
        measured: (N,) bool, set in place to whether the copied vector is finite.
    """
    if sem.dtype == np.float16:
        bits = np.ascontiguousarray(sem).view(np.uint16)
        compiled_call(_sample_half, bits, _HALF_TO_FLOAT, index, rows, cols, probs, measured)
    else:
        sem = np.ascontiguousarray(sem)
        compiled_call(_sample_float, sem, index, rows, cols, probs, measured)
