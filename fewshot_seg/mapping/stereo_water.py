"""Water from stereo in ``fewshot map``.

The stereo points classed water are fitted with one plane
(:func:`fewshot_seg.mapping.water.fit_plane_ransac`) and fused onto it along their camera
rays: the pixel of a stereo point says exactly where the camera looked, its depth only
roughly (stereo noise grows with the square of the depth, three times more on water's
weak texture, :mod:`fewshot_seg.synth.camera`). Each water point's ray is intersected with
the plane, and the intersection is fused, when it lies within ``RAY_FACTOR`` of the
measured depth either way: the water the cameras saw is placed on its surface out to the
semantic range, where moving the few inliers within 5 cm of the plane onto it (the
earlier rule) kept mainly the nearest metres.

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
#: (3,) the vehicle's position (m) when it was taken, (3,) the camera's centre (m).
WaterFrame = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

#: A ray's intersection with the water plane is fused when it lies within this factor of
#: the stereo depth (nearer or farther): the depth's noise, not a different surface.
RAY_FACTOR = 2.0


def stereo_water_points(
    log: LogFolder,
    projector: CameraProjector,
    *,
    water: int,
    voxel_size: float,
    reach: float | None = None,
) -> list[WaterFrame]:
    """Stereo points classed water, one :data:`WaterFrame` per stereo frame that has any.

    Each frame keeps one point per voxel (the first), so memory grows with the water's area,
    not with the number of stereo frames times their resolution. With ``reach`` (m, the
    map's ``semantic_range``) only the points whose measured depth could lie that near the
    vehicle are kept (within ``RAY_FACTOR`` times it; the ray decides, in
    :func:`fuse_water_plane`): a stereo water point exists only for its class.

    Args:
        log: the log folder.
        projector: the map's camera semantics (frames of cameras it does not hold are
            skipped).
        water: the water class index.
        voxel_size: the map's voxel edge (m).
        reach: keep points within ``RAY_FACTOR`` times this distance (m) of the vehicle;
            None: all.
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
                points, np.eye(4), camera, sem_size=(sem.shape[2], sem.shape[1])
            )
            probs = sem[:, rows, cols].T.astype(np.float32)
            valid = np.isfinite(probs).all(axis=1)
            is_water = valid & (np.argmax(np.nan_to_num(probs, nan=-1), axis=1) == water)
            if not is_water.any():
                continue
            T_world_vehicle = log.poses.at(stamp)
            T_world_camera = T_world_vehicle @ camera.T_vehicle_camera
            world = apply_transform(T_world_camera, points[inside[is_water]])
            near = np.ones(len(world), bool)
            if reach is not None:
                # A noisy depth may put a point within reach beyond it: its ray decides.
                offset = world - T_world_vehicle[:3, 3]
                far = reach * RAY_FACTOR
                near = np.einsum("ij,ij->i", offset, offset) <= far * far
                if not near.any():
                    continue
            world, water_probs = world[near], probs[is_water][near]
            _, first = np.unique(
                np.floor(world / voxel_size).astype(np.int64), axis=0, return_index=True
            )
            out.append(
                (world[first], water_probs[first], T_world_vehicle[:3, 3], T_world_camera[:3, 3])
            )
    return out


def fuse_water_plane(
    vmap: VoxelMap, frames: list[WaterFrame], *, threshold: float, reach: float | None = None
) -> dict[str, Any] | None:
    """Fit one plane through the water points of ``frames`` and fuse them onto it.

    Each point's camera ray meets the plane (module docstring); the intersections within
    :data:`RAY_FACTOR` of the measured depth are fused as water measurements, one per voxel
    and frame, with the range measured from the vehicle.

    Args:
        vmap: the map the water voxels are fused into.
        frames: from :func:`stereo_water_points`.
        threshold: RANSAC inlier distance (m).
        reach: fuse only intersections this near the vehicle (m, the semantic range).

    Returns:
        the ``water_plane`` entry of ``map.yaml`` (normal, offset, inliers, points, and
        ``fused``: the intersections fused), or None when there are no points or no plane
        fits.
    """
    if not frames:
        return None
    fit = fit_plane_ransac(np.concatenate([f[0] for f in frames]), threshold=threshold)
    if fit is None:
        return None
    plane, inliers = fit
    fused = 0
    voxel = vmap.voxel_size
    for world, probs, origin, centre in frames:
        hits, t = plane.along_rays(centre, world)
        keep = (t >= 1.0 / RAY_FACTOR) & (t <= RAY_FACTOR)
        if reach is not None:
            keep &= ((hits - origin) ** 2).sum(axis=1) <= reach * reach
        hits, water_probs = hits[keep], probs[keep]
        _, first = np.unique(np.floor(hits / voxel).astype(np.int64), axis=0, return_index=True)
        vmap.integrate(hits[first], origin, water_probs[first])
        fused += len(first)
    return {
        "normal": [float(v) for v in plane.normal],
        "offset": float(plane.offset),
        "inliers": int(inliers.sum()),
        "points": int(len(inliers)),
        "fused": int(fused),
    }
