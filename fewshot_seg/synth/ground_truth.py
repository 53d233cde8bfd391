"""The ground truth of a simulated drive: the voxels a map of it can hold.

And when the hazard of a popup was seen close up.

Ground-truth voxels are the voxels (``floor(world / voxel_size)``) of every surface point a
LiDAR beam met (noise free, including beams later lost to dropouts or the water's specular
reflection) and of the camera-visible water surface, each labelled with the majority class
of its points (obstacles win ties).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fewshot_seg.synth.biomes import OBSTACLE, WATER
from fewshot_seg.synth.camera import PinholeCamera, Render
from fewshot_seg.synth.segmenter_sim import ours10_to_offroad6

__all__ = ["close_voxels", "ground_truth_voxels", "voxel_counts", "water_surface_points"]


def water_surface_points(
    view: Render, camera: PinholeCamera, T_world_camera: np.ndarray, *, stride: int
) -> np.ndarray:
    """(M, 3) float32 world points (m) of the water the camera sees, noise free.

    One point every ``stride`` pixels (the stereo stride), where the render has a distance.
    """
    water = view.label == WATER
    if not water.any():
        return np.zeros((0, 3), np.float32)
    sub = np.zeros_like(water)
    sub[::stride, ::stride] = True
    sel = water & sub & np.isfinite(view.distance)
    rays = camera.rays().reshape(camera.height, camera.width, 3)[sel]
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    return (t + (rays * view.distance[sel][:, None]) @ R.T).astype(np.float32)


def voxel_counts(
    points: np.ndarray, cls: np.ndarray, obj: np.ndarray, *, size: float
) -> pd.DataFrame:
    """Points per (voxel, ours10 class, object) of one frame."""
    keys = np.floor(points / size).astype(np.int32)
    frame = pd.DataFrame(
        {
            "ix": keys[:, 0],
            "iy": keys[:, 1],
            "iz": keys[:, 2],
            "class_ours10": cls.astype(np.int16),
            "object_id": obj.astype(np.int32),
            "points": np.ones(len(cls), np.uint32),
        }
    )
    return frame.groupby(["ix", "iy", "iz", "class_ours10", "object_id"], as_index=False)[
        "points"
    ].sum()


def ground_truth_voxels(counts: list[pd.DataFrame], voxel_size: float) -> pd.DataFrame:
    """Majority (class, object) per voxel from per-frame point counts.

    Returns:
        A table: ix, iy, iz int32; x, y, z voxel centre float32 (m); class int16 (offroad6);
        class_ours10 int16; object_id int32 (-1 terrain / water); points uint32.
    """
    keys = ["ix", "iy", "iz"]
    table = pd.concat(counts, ignore_index=True)
    table = table.groupby(keys + ["class_ours10", "object_id"], as_index=False).agg(
        points=("points", "sum")
    )
    total = table.groupby(keys)["points"].transform("sum")
    # Obstacles win ties: a hazard voxel shared with a bush must not vanish into it.
    table["rank"] = table["points"] * 4 + (table["class_ours10"] == OBSTACLE)
    best = table.sort_values(keys + ["rank"], ascending=[True, True, True, False])
    best = best.drop_duplicates(keys, keep="first").copy()
    best["points"] = total.loc[best.index].astype(np.uint32)
    out = pd.DataFrame(
        {
            "ix": best["ix"].astype(np.int32).to_numpy(),
            "iy": best["iy"].astype(np.int32).to_numpy(),
            "iz": best["iz"].astype(np.int32).to_numpy(),
        }
    )
    for axis, key in zip("xyz", keys, strict=True):
        out[axis] = ((out[key].to_numpy() + 0.5) * voxel_size).astype(np.float32)
    out["class"] = ours10_to_offroad6(best["class_ours10"].to_numpy()).astype(np.int16)
    out["class_ours10"] = best["class_ours10"].to_numpy().astype(np.int16)
    out["object_id"] = best["object_id"].to_numpy().astype(np.int32)
    out["points"] = best["points"].to_numpy().astype(np.uint32)
    return out


def close_voxels(
    points: np.ndarray,
    *,
    view: Render,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    hazard: int,
    voxel_size: float,
    max_range: float,
) -> list[tuple[int, int, int]]:
    """Voxels of hazard beam hits (N, 3 world) that the camera sees as the hazard, close up."""
    if len(points) == 0:
        return []
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    local = (points - t) @ R
    z = local[:, 2]
    front = z > 0.1
    u = np.rint(camera.fx * local[:, 0] / np.where(front, z, 1) + camera.cx).astype(np.int64)
    v = np.rint(camera.fy * local[:, 1] / np.where(front, z, 1) + camera.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    inside &= np.linalg.norm(local, axis=1) < max_range
    ok = np.zeros(len(points), bool)
    idx = np.flatnonzero(inside)
    ok[idx] = view.obj[v[idx], u[idx]] == hazard
    keys = np.unique(np.floor(points[ok] / voxel_size).astype(np.int64), axis=0)
    return [(int(x), int(y), int(z)) for x, y, z in keys]
