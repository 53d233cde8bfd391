"""A rotating multi-beam LiDAR (Velodyne VLP-32C-like), simulated by ray casting.

Each scan is one full revolution treated as a snapshot at the scan's stamp (no motion
distortion: the vehicle moves a few centimetres per revolution at trail speeds). Beams pass
partly through porous objects (bushes, canopies); water mostly returns nothing (specular).
Returns get Gaussian range noise and a few random dropouts; intensity follows the class's
reflectivity and the incidence angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.synth.biomes import NUM_OURS10, WATER
from fewshot_seg.synth.raycast import cast_rays
from fewshot_seg.synth.world import World

#: VLP-32C beam elevations (degrees), bottom to top: dense around the horizon.
VLP32_ELEVATIONS = (
    -25.0,
    -15.639,
    -11.31,
    -8.843,
    -7.254,
    -6.148,
    -5.333,
    -4.667,
    -4.0,
    -3.667,
    -3.333,
    -3.0,
    -2.667,
    -2.333,
    -2.0,
    -1.667,
    -1.333,
    -1.0,
    -0.667,
    -0.333,
    0.0,
    0.333,
    0.667,
    1.0,
    1.333,
    1.667,
    2.333,
    3.333,
    4.667,
    7.0,
    10.333,
    15.0,
)

# Reflectivity per ours10 class (0..1): vegetation is bright in the near infrared.
_REFLECTIVITY = np.array([0.35, 0.4, 0.6, 0.55, 0.7, 0.3, 0.3, 0.25, 0.05, 0.0], np.float32)


@dataclass(frozen=True)
class LidarModel:
    """A rotating multi-beam LiDAR.

    Attributes:
        elevations: beam elevations (degrees).
        azimuth_steps: firings per revolution (VLP-32C: 1800 at 10 Hz; fewer is faster).
        max_range: farthest return (m).
        range_sigma: range noise (m, 1 sigma).
        dropout: share of returns lost at random.
        water_return: share of beams on water that still return.
    """

    elevations: tuple[float, ...] = VLP32_ELEVATIONS
    azimuth_steps: int = 900
    max_range: float = 80.0
    range_sigma: float = 0.015
    dropout: float = 0.01
    water_return: float = 0.15

    def directions(self) -> np.ndarray:
        """(B * S, 3) float32 unit beam directions in the lidar frame (x forward, z up).

        In firing order: azimuth-major, all beams per firing.
        """
        az = np.linspace(0, 2 * np.pi, self.azimuth_steps, endpoint=False)
        el = np.radians(np.asarray(self.elevations))
        a, e = np.meshgrid(az, el, indexing="ij")
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)
        return d.reshape(-1, 3).astype(np.float32)


@dataclass
class Scan:
    """One simulated scan.

    Attributes:
        points: (N, 4) float32 x, y, z (m, lidar frame) and intensity (0..1): the returns.
        cls: (N,) uint8 true ours10 class of each return.
        obj: (N,) int32 object id of each return (-1 terrain).
        truth_world: (M, 3) float32 noise-free world points of every beam that met a
            surface (also those lost to dropouts or water), for the ground-truth voxels.
        truth_cls: (M,) uint8 their ours10 classes; truth_obj: (M,) int32 object ids.
    """

    points: np.ndarray
    cls: np.ndarray
    obj: np.ndarray
    truth_world: np.ndarray
    truth_cls: np.ndarray
    truth_obj: np.ndarray


def simulate_scan(
    world: World, model: LidarModel, T_world_lidar: np.ndarray, *, rng: np.random.Generator
) -> Scan:
    """Cast one revolution of the LiDAR from ``T_world_lidar`` (4x4, lidar pose in the world)."""
    dirs_lidar = model.directions()
    R = np.asarray(T_world_lidar[:3, :3], np.float32)
    dirs = dirs_lidar @ R.T
    hits = cast_rays(world, T_world_lidar[:3, 3], dirs, max_range=model.max_range, porous=rng)
    hit = hits.hit
    truth_world = hits.point[hit]
    truth_cls = hits.cls[hit]
    truth_obj = hits.obj[hit]
    keep = hit & (rng.random(len(hit)) >= model.dropout)
    keep &= (hits.cls != WATER) | (rng.random(len(hit)) < model.water_return)
    r = hits.t[keep] + rng.normal(0, model.range_sigma, int(keep.sum())).astype(np.float32)
    xyz = dirs_lidar[keep] * r[:, None]
    cos_inc = np.abs((hits.normal[keep] * dirs[keep]).sum(1))
    refl = _REFLECTIVITY[np.minimum(hits.cls[keep], NUM_OURS10 - 1)]
    intensity = np.clip(refl * (0.3 + 0.7 * cos_inc) + rng.normal(0, 0.02, len(r)), 0, 1)
    points = np.c_[xyz, intensity].astype(np.float32)
    return Scan(points, hits.cls[keep], hits.obj[keep], truth_world, truth_cls, truth_obj)
