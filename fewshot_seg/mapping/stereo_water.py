"""Water from stereo in ``fewshot map``.

The stereo points classed water are fitted with one plane
(:func:`fewshot_seg.mapping.water.fit_plane_ransac`) and fused onto it.

LiDAR returns from water are reflections, so the build leaves them out; the water voxels
come from here, after every scan is fused.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fewshot_seg.core.geometry import apply_transform, project_to_pixels
from fewshot_seg.formats.logs.folder import LogFolder, read_stereo
from fewshot_seg.mapping.projection import CameraProjector
from fewshot_seg.mapping.voxel_map import VoxelMap
from fewshot_seg.mapping.water import fit_plane_ransac

#: One stereo frame's water: (M, 3) float world points (m), (M, C) float32 probabilities,
#: (3,) the vehicle's position (m) when it was taken.
WaterFrame = tuple[np.ndarray, np.ndarray, np.ndarray]


def stereo_water_points(
    log: LogFolder,
    projector: CameraProjector,
    water: int,
    voxel_size: float,
    reach: float | None = None,
) -> list[WaterFrame]:
    """Stereo points classed water, one :data:`WaterFrame` per stereo frame that has any.

    Each frame keeps one point per voxel (the first), so memory grows with the water's area,
    not with the number of stereo frames times their resolution. With ``reach`` (m, the
    map's ``semantic_range``) only the points that near the vehicle are kept: a stereo water
    point exists only for its class.

    Args:
        log: the log folder.
        projector: the map's camera semantics (frames of cameras it does not hold are
            skipped).
        water: the water class index.
        voxel_size: the map's voxel edge (m).
        reach: keep points within this distance (m) of the vehicle; None: all.
    """
    out = []
    for name, stream in log.stereo.items():
        camera = log.calibration.cameras[name]
        if camera not in projector.cameras:
            continue
        for stamp in stream.stamps:
            stamp = int(stamp)
            if not log.poses.covers(stamp):
                continue
            frame = projector.source.nearest(name, stamp)
            if frame is None:
                continue
            points = read_stereo(stream.files[stamp])
            points = points[np.isfinite(points).all(axis=1) & (points[:, 2] > 0)]
            sem = projector.source.get(name, frame)
            # Stereo points are in the camera's own frame: project with the identity.
            inside, rows, cols = project_to_pixels(
                points, np.eye(4), camera, (sem.shape[2], sem.shape[1])
            )
            probs = sem[:, rows, cols].T.astype(np.float32)
            valid = np.isfinite(probs).all(axis=1)
            is_water = valid & (np.argmax(np.nan_to_num(probs, nan=-1), axis=1) == water)
            if not is_water.any():
                continue
            T_world_vehicle = log.poses.at(stamp)
            world = apply_transform(
                T_world_vehicle @ camera.T_vehicle_camera, points[inside[is_water]]
            )
            near = np.ones(len(world), bool)
            if reach is not None:
                offset = world - T_world_vehicle[:3, 3]
                near = np.einsum("ij,ij->i", offset, offset) <= reach * reach
                if not near.any():
                    continue
            world, water_probs = world[near], probs[is_water][near]
            _, first = np.unique(
                np.floor(world / voxel_size).astype(np.int64), axis=0, return_index=True
            )
            out.append((world[first], water_probs[first], T_world_vehicle[:3, 3]))
    return out


def fuse_water_plane(
    vmap: VoxelMap, frames: list[WaterFrame], threshold: float
) -> dict[str, Any] | None:
    """Fit one plane through the water points of ``frames`` and fuse its inliers onto it.

    Args:
        vmap: the map the water voxels are fused into.
        frames: from :func:`stereo_water_points`.
        threshold: RANSAC inlier distance (m).

    Returns:
        the ``water_plane`` entry of ``map.yaml`` (normal, offset, inliers, points), or None
        when there are no points or no plane fits.
    """
    if not frames:
        return None
    fit = fit_plane_ransac(np.concatenate([f[0] for f in frames]), threshold=threshold)
    if fit is None:
        return None
    plane, inliers = fit
    offset = 0
    for world, probs, origin in frames:
        keep = inliers[offset : offset + len(world)]
        offset += len(world)
        vmap.integrate(plane.project(world[keep]), origin, probs[keep])
    return {
        "normal": [float(v) for v in plane.normal],
        "offset": float(plane.offset),
        "inliers": int(inliers.sum()),
        "points": int(len(inliers)),
    }
