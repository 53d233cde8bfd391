"""A small synthetic log folder with known geometry and classes, for tests and benchmarks.

The world (offroad6 classes): a flat ground plane z = 0 that is a trail (ground) for
|y| < 2 m and grass elsewhere, a puddle (water) on the trail, and a box obstacle beside it.
LiDAR beams and camera pixels are ray-cast against it, so scans, semantics and stereo agree
exactly with the geometry; LiDAR beams that hit the puddle return its mirror image below the
surface, as real water does. The vehicle drives along x with a slow yaw; poses are given at
other stamps than the scans, so every scan needs an interpolated pose.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fewshot_seg.core.classes import class_indices
from fewshot_seg.core.geometry import (
    CameraModel,
    apply_transform,
    invert_transform,
    make_transform,
    quaternion_from_transform,
)
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.logs import LogCalibration, LogWriter

#: The world's ontology, and the indices of its classes, from its YAML.
ONTOLOGY = load_ontology("offroad6")
GROUND, GRASS, VEGETATION, OBSTACLE, WATER, SKY = class_indices(
    ONTOLOGY, ("ground", "grass", "vegetation", "obstacle", "water", "sky")
)
NUM_CLASSES = ONTOLOGY.num_classes


@dataclass(frozen=True)
class Scene:
    """Geometry of the synthetic world (m)."""

    trail_half_width: float = 2.0
    box_min: tuple[float, float, float] = (6.0, 2.5, 0.0)
    box_max: tuple[float, float, float] = (7.0, 3.5, 1.5)
    water_min: tuple[float, float] = (9.0, -1.5)
    water_max: tuple[float, float] = (12.0, 1.5)
    max_range: float = 40.0

    def classify_ground(self, xy: np.ndarray) -> np.ndarray:
        """Class of ground points (N, 2): trail, grass or water."""
        cls = np.where(np.abs(xy[:, 1]) < self.trail_half_width, GROUND, GRASS)
        wet = (
            (xy[:, 0] >= self.water_min[0])
            & (xy[:, 0] <= self.water_max[0])
            & (xy[:, 1] >= self.water_min[1])
            & (xy[:, 1] <= self.water_max[1])
        )
        return np.where(wet, WATER, cls)

    def raycast(self, origins: np.ndarray, directions: np.ndarray, max_range: float | None = None):
        """Cast rays (N, 3) origins / unit directions against the scene.

        Returns (t (N,) float64 hit distance, inf where nothing within ``max_range`` (default:
        the LiDAR's); cls (N,) int64 class of the hit, SKY where none).
        """
        max_range = self.max_range if max_range is None else max_range
        origins = np.broadcast_to(origins, directions.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(directions[:, 2] < -1e-9, -origins[:, 2] / directions[:, 2], np.inf)
            lo = (np.asarray(self.box_min) - origins) / directions
            hi = (np.asarray(self.box_max) - origins) / directions
        t_near = np.nanmax(np.minimum(lo, hi), axis=1)
        t_far = np.nanmin(np.maximum(lo, hi), axis=1)
        t_box = np.where((t_near <= t_far) & (t_far > 0), np.maximum(t_near, 0), np.inf)
        t = np.minimum(t_ground, t_box)
        t = np.where(t <= max_range, t, np.inf)
        cls = np.full(len(t), SKY, dtype=np.int64)
        box = np.isfinite(t) & (t_box <= t_ground)
        ground = np.isfinite(t) & ~box
        cls[box] = OBSTACLE
        hit = origins[ground] + t[ground, None] * directions[ground]
        cls[ground] = self.classify_ground(hit[:, :2])
        return t, cls

    def voxel_classes(self, centres: np.ndarray, voxel_size: float) -> np.ndarray:
        """Ground-truth class of voxels by their centres (N, 3): -1 for empty space."""
        half = voxel_size / 2
        inside_box = np.all(
            (centres >= np.asarray(self.box_min) - half * 1.01)
            & (centres <= np.asarray(self.box_max) + half * 1.01),
            axis=1,
        )
        # Points at z = 0 fall in the voxel above or, by rounding, the one below the plane.
        on_ground = np.abs(centres[:, 2]) <= half * 1.01
        cls = np.full(len(centres), -1, dtype=np.int64)
        cls[on_ground] = self.classify_ground(centres[on_ground, :2])
        cls[inside_box] = OBSTACLE
        return cls


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def vehicle_pose(t: float, speed: float, yaw_rate: float) -> np.ndarray:
    """T_world_vehicle at time t (s): along a circle arc from the origin, heading +x."""
    yaw = yaw_rate * t
    if abs(yaw_rate) < 1e-9:
        xy = np.array([speed * t, 0.0])
    else:
        r = speed / yaw_rate
        xy = np.array([r * np.sin(yaw), r * (1 - np.cos(yaw))])
    return make_transform(_rot(yaw), np.r_[xy, 0.0])


# Camera axes in the vehicle frame (OpenCV: x right, y down, z forward).
_FRONT = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
_LEFT = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def _pitch_down(R: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return R @ Rx.T  # rotate about the camera's own x axis: the view tilts towards the ground


def make_cameras(names: tuple[str, ...], width: int, height: int) -> dict[str, CameraModel]:
    """Cameras on a 1.5 m mast: the first looks ahead, the second to the left, then right."""
    mounts = [_FRONT, _LEFT, _LEFT @ np.diag([-1.0, 1, -1])]
    K = np.array([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1.0]])
    dist = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
    out = {}
    for i, name in enumerate(names):
        R = _pitch_down(mounts[i % 3], 15.0)
        out[name] = CameraModel(name, width, height, K, dist, make_transform(R, [0.2, 0, 1.5]))
    return out


def make_lidars(names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """LiDARs on the roof: the first centred, the others offset and yawed."""
    out = {}
    for i, name in enumerate(names):
        out[name] = make_transform(_rot(0.3 * i), [0.1 * i, -0.2 * i, 1.8 + 0.1 * i])
    return out


def pixel_rays(camera: CameraModel, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (P, 3) in the camera frame through pixel centres, and (P, 2) int (u, v)."""
    import cv2

    u, v = np.meshgrid(np.arange(0, camera.width, step), np.arange(0, camera.height, step))
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    normalised = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    rays = np.c_[normalised, np.ones(len(normalised))]
    return rays / np.linalg.norm(rays, axis=1, keepdims=True), uv.astype(np.int64)


def lidar_rays(
    azimuths: int, beams: int, elevation: tuple[float, float] = (-25.0, 5.0)
) -> np.ndarray:
    """(azimuths * beams, 3) unit rays of a spinning LiDAR over ``elevation`` degrees."""
    az = np.linspace(0, 2 * np.pi, azimuths, endpoint=False)
    el = np.radians(np.linspace(elevation[0], elevation[1], beams))
    a, e = np.meshgrid(az, el)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def render_scan(scene: Scene, T_world_lidar: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(N, 4) float32 scan in the lidar frame.

    No-returns are all-zero rows (KITTI style); water hits return their mirror image 0.5 m below
    the surface.
    """
    origin = T_world_lidar[:3, 3]
    dirs = rays @ T_world_lidar[:3, :3].T
    t, cls = scene.raycast(origin, dirs)
    hit = np.isfinite(t)
    world = origin + np.where(hit, t, 0)[:, None] * dirs
    wet = cls == WATER
    world[wet, 2] = -0.5
    local = apply_transform(invert_transform(T_world_lidar), world)
    out = np.zeros((len(rays), 4), dtype=np.float32)
    out[hit, :3] = local[hit]
    out[hit, 3] = 0.5
    return out


def render_semantics(
    scene: Scene,
    T_world_camera: np.ndarray,
    camera: CameraModel,
    confidence: float = 0.9,
    rays: tuple | None = None,
):
    """Simulated class probabilities and the true class image for one camera pose.

    (C, H, W) float16 probabilities (``confidence`` on the true class, the rest spread) and the
    (H, W) true class image; ``rays`` is ``pixel_rays(camera)``.
    """
    rays, uv = pixel_rays(camera) if rays is None else rays
    # Cameras see the ground to the horizon, farther than the LiDAR reaches.
    t, cls = scene.raycast(T_world_camera[:3, 3], rays @ T_world_camera[:3, :3].T, np.inf)
    label = np.zeros((camera.height, camera.width), dtype=np.int64)
    label[uv[:, 1], uv[:, 0]] = cls
    probs = np.full(
        (NUM_CLASSES, camera.height, camera.width),
        (1 - confidence) / (NUM_CLASSES - 1),
        dtype=np.float32,
    )
    np.put_along_axis(probs, label[None], confidence, axis=0)
    return probs.astype(np.float16), label


def render_stereo(
    scene: Scene,
    T_world_camera: np.ndarray,
    camera: CameraModel,
    rng: np.random.Generator,
    max_depth: float = 25.0,
    rays: tuple | None = None,
) -> np.ndarray:
    """(N, 3) float32 stereo points in the camera frame (every 2nd pixel, 1 cm noise)."""
    rays, _ = pixel_rays(camera, step=2) if rays is None else rays
    t, _ = scene.raycast(T_world_camera[:3, 3], rays @ T_world_camera[:3, :3].T)
    keep = np.isfinite(t) & (t * rays[:, 2] < max_depth)
    points = rays[keep] * t[keep, None]
    return (points + rng.normal(0, 0.01, points.shape)).astype(np.float32)


def write_synthetic_log(
    dst: str | os.PathLike[str],
    *,
    scans: int = 6,
    lidars: tuple[str, ...] = ("top",),
    cameras: tuple[str, ...] = ("front",),
    image_size: tuple[int, int] = (80, 60),
    lidar_shape: tuple[int, int] = (360, 16),
    lidar_elevation: tuple[float, float] = (-25.0, 5.0),
    rate_hz: float = 10.0,
    speed: float = 2.0,
    yaw_rate: float = 0.1,
    semantics: bool = True,
    images: bool = True,
    stereo: bool = False,
    scene: Scene = Scene(),
    seed: int = 0,
    overwrite: bool = False,
) -> Path:
    """Write the synthetic world's log folder to ``dst`` and return its path.

    Scans of all lidars share stamps ``k / rate_hz``; camera frames are 10 ms later (within
    the default ``max_dt``); poses are at ``(k + 0.5) / rate_hz`` and one before the start.
    """
    rng = np.random.default_rng(seed)
    width, height = image_size
    cams = make_cameras(cameras, width, height)
    lids = make_lidars(lidars)
    rays = lidar_rays(*lidar_shape, lidar_elevation)
    t0 = 1_700_000_000 * 10**9
    period = int(round(1e9 / rate_hz))
    camera_rays = {name: pixel_rays(cam) for name, cam in cams.items()}
    stereo_rays = {name: pixel_rays(cam, step=2) for name, cam in cams.items()}
    with LogWriter(dst, overwrite=overwrite) as log:
        log.calibration = LogCalibration(ONTOLOGY.name, cams, lids)
        for k in range(-1, scans + 1):
            stamp = t0 + k * period + period // 2
            T = vehicle_pose((stamp - t0) * 1e-9, speed, yaw_rate)
            log.add_pose(stamp, T[:3, 3], quaternion_from_transform(T))
        for k in range(scans):
            stamp = t0 + k * period
            T_world_vehicle = vehicle_pose(k / rate_hz, speed, yaw_rate)
            for name, T_vl in lids.items():
                log.write_scan(name, stamp, render_scan(scene, T_world_vehicle @ T_vl, rays))
            frame = stamp + 10_000_000
            T_frame = vehicle_pose((frame - t0) * 1e-9, speed, yaw_rate)
            for name, cam in cams.items():
                T_wc = T_frame @ cam.T_vehicle_camera
                probs, label = render_semantics(scene, T_wc, cam, rays=camera_rays[name])
                if semantics:
                    log.write_semantics(name, frame, probs)
                if images:
                    palette = np.array(
                        [
                            [150, 110, 60],
                            [120, 220, 60],
                            [20, 100, 20],
                            [230, 30, 30],
                            [30, 110, 255],
                            [150, 200, 255],
                        ],
                        dtype=np.uint8,
                    )
                    log.write_image(name, frame, palette[label])
                if stereo:
                    log.write_stereo(
                        name, frame, render_stereo(scene, T_wc, cam, rng, rays=stereo_rays[name])
                    )
    return Path(dst)
