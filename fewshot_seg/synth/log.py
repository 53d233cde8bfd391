"""`fewshot synth log`: a simulated drive written as a log folder (DESIGN section 8), with
the ground truth that makes a semantic map measurable.

```
LOG/
  log.yaml  poses.csv  lidar/velodyne/<ns>.bin  camera/front/<ns>.png
  semantics/front/<ns>.npy   # simulated segmenter, float16 (6, H, W), offroad6
  stereo/front/<ns>.npy      # float32 N x 3, camera frame, noisy, holes on water
  gt_voxels.parquet          # true class of every occupied voxel
  gt/front/<ns>.png          # dense ours10 ground truth of each camera frame
  labels/front/<ns>.png      # with ``LogOptions.labels``: the same, as the log format's
                             #   camera labels (log.yaml camera_labels: ours10 -> offroad6)
  scenario.yaml              # voxel size, hazards, the scans of the close view and reverse
```

Ground-truth voxels are the voxels (``floor(world / voxel_size)``) of every surface point a
LiDAR beam met (noise free, including beams later lost to dropouts or the water's specular
reflection) and of the camera-visible water surface, each labelled with the majority class
of its points. They are the voxels a map of this drive can hold.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_directory
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.synth.biomes import OBSTACLE, WATER, get_biome
from fewshot_seg.synth.camera import PinholeCamera, render, stereo_points
from fewshot_seg.synth.lidar import LidarModel, simulate_scan
from fewshot_seg.synth.noise import stream
from fewshot_seg.synth.scenarios import Scenario, make_scenario
from fewshot_seg.synth.segmenter_sim import SegmenterNoise, ours10_to_offroad6, simulate_semantics

CAMERA = "front"
LIDAR = "velodyne"
START_NS = 1_700_000_000_000_000_000
#: A hazard point is "seen at close range" when a beam hits it within this range of the
#: camera and the camera's pixel there shows the hazard (not the bush in front of it).
CLOSE_RANGE_M = 8.0

#: Camera pose in the vehicle frame: 0.3 m ahead, 1.5 m up, pitched 6 degrees down by
#: default (``LogOptions.camera_pitch_deg``).
CAMERA_PITCH_DEG = 6.0
_R_VEHICLE_CAMERA0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def vehicle_camera_transform(pitch_deg: float = CAMERA_PITCH_DEG) -> np.ndarray:
    """(4, 4) T_vehicle_camera of the front camera (OpenCV axes), pitched ``pitch_deg``
    degrees down.
    """
    pitch_rad = np.radians(pitch_deg)
    c, s = np.cos(pitch_rad), np.sin(pitch_rad)
    pitch = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T = np.eye(4)
    T[:3, :3] = pitch @ _R_VEHICLE_CAMERA0
    T[:3, 3] = (0.3, 0.0, 1.5)
    return T


def vehicle_lidar_transform() -> np.ndarray:
    """(4, 4) T_vehicle_lidar: on the roof, 1.9 m up, axes as the vehicle's."""
    T = np.eye(4)
    T[2, 3] = 1.9
    return T


@dataclass(frozen=True)
class LogOptions:
    """Options of :func:`write_synth_log`.

    Attributes:
        size: camera (width, height) in pixels.
        rate_hz: scan (and camera) rate.
        azimuth_steps: LiDAR firings per revolution.
        voxel_size: edge (m) of the ground-truth voxels.
        hfov_deg: camera horizontal field of view.
        stereo_stride: one stereo point every this many pixels.
        camera_pitch_deg: downward pitch of the front camera (degrees). A model trained on
            views pitched otherwise (the paper biomes' datasets are 19-36 degrees down) meets
            a camera-geometry domain gap on a drive with the default 6.
        labels: also write every frame's dense ground truth as the log's camera labels
            (``labels/front/<ns>.png``, ours10, declared in log.yaml as ``camera_labels:
            {ontology: ours10, remap: ours10}``): what ``fewshot synth frames-to-dataset``
            turns into the labels of picked frames.
    """

    size: tuple[int, int] = (320, 240)
    rate_hz: float = 5.0
    azimuth_steps: int = 900
    voxel_size: float = 0.2
    hfov_deg: float = 100.0
    stereo_stride: int = 4
    camera_pitch_deg: float = CAMERA_PITCH_DEG
    labels: bool = False


#: The camera labels' ontology and the remap to the log's (``log.yaml`` camera_labels): the
#: renderer's own classes, so that sparsifying them follows ``fewshot synth dataset``
#: (sparsify in ours10, then remap), the way the datasets a model trains on were made.
CAMERA_LABELS = {"ontology": "ours10", "remap": "ours10"}


def stamped_folders(options: LogOptions) -> tuple[str, ...]:
    """The per-frame folders a synthetic log holds (files named ``<stamp_ns><suffix>``)."""
    from fewshot_seg.formats.logs.folder import CAMERA_LABELS_FOLDER

    base = (
        f"lidar/{LIDAR}",
        f"camera/{CAMERA}",
        f"semantics/{CAMERA}",
        f"stereo/{CAMERA}",
        f"gt/{CAMERA}",
    )
    return (*base, f"{CAMERA_LABELS_FOLDER}/{CAMERA}") if options.labels else base


def _pose_key(T_world_vehicle: np.ndarray) -> int:
    """A key of the pose (to the millimetre): the random stream of a frame is a function of
    where the vehicle is, so the same pose gives the same measurements. A vehicle standing
    still, or backing over its own track, sees what it saw before (as a deterministic
    segmenter would), rather than fresh noise that a closest-range rule would take as new
    evidence.
    """
    import zlib

    return zlib.crc32(np.round(T_world_vehicle[:3, :4] * 1000).astype(np.int64).tobytes())


def _quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(4,) (qx, qy, qz, qw) of a rotation about z (the vehicle stays level: yaw only)."""
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def _voxel_counts(
    points: np.ndarray, cls: np.ndarray, obj: np.ndarray, size: float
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
    table = table.groupby(keys + ["class_ours10", "object_id"], as_index=False)["points"].sum()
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


def write_synth_log(
    out: str | os.PathLike[str],
    scenario: str,
    biome: str,
    seed: int,
    options: LogOptions = LogOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Simulate a drive and write it as a log folder, atomically.

    Args:
        out: the log folder to create.
        scenario: ``drive``, ``popup``, ``overhang`` or ``water``.
        biome: the biome preset.
        seed: everything is a function of it (same seed, same bytes).
        options: sensor and ground-truth options.
        overwrite: replace an existing ``out``.
        progress: called as ``progress(scans done, scans total)``.

    Returns:
        The contents of ``scenario.yaml``.

    Raises:
        FewshotError: unknown scenario or biome, bad options, ``out`` exists.
    """
    preset = get_biome(biome)
    width, height = options.size
    if width < 16 or height < 16:
        raise FewshotError("--size", "the camera needs at least 16x16 pixels")
    if options.azimuth_steps < 8:
        raise FewshotError("--azimuth-steps", "must be >= 8")
    if not options.voxel_size > 0:
        raise FewshotError("--voxel-size", "must be a positive number of metres")
    if not -10.0 <= options.camera_pitch_deg <= 60.0:
        raise FewshotError("--camera-pitch", "must be between -10 and 60 degrees (down)")
    scene = make_scenario(scenario, preset, seed, options.rate_hz)
    camera = PinholeCamera.from_fov(width, height, options.hfov_deg)
    lidar = LidarModel(azimuth_steps=options.azimuth_steps)
    T_vc = vehicle_camera_transform(options.camera_pitch_deg)
    T_vl = vehicle_lidar_transform()
    poses = scene.poses()
    dt_ns = int(round(1e9 / options.rate_hz))
    stamps = START_NS + dt_ns * np.arange(len(poses), dtype=np.int64)
    hazard = scene.meta.get("hazard", {}).get("object_id")
    visible: list[int] = []
    hazard_range: list[float] = []
    close_first: dict[tuple[int, int, int], int] = {}
    counts: list[pd.DataFrame] = []
    with atomic_directory(out, overwrite=overwrite) as root:
        for sub in stamped_folders(options):
            (root / sub).mkdir(parents=True)
        for k, (stamp, T_wv) in enumerate(zip(stamps, poses, strict=True)):
            rng = stream(seed, f"log/{scenario}/pose", _pose_key(T_wv))
            scan = simulate_scan(scene.world, lidar, T_wv @ T_vl, rng)
            np.ascontiguousarray(scan.points, np.float32).tofile(
                root / f"lidar/{LIDAR}/{stamp}.bin"
            )
            T_wc = T_wv @ T_vc
            view = render(scene.world, camera, T_wc, rng)
            from fewshot_seg.formats.images import write_label, write_rgb

            write_rgb(root / f"camera/{CAMERA}/{stamp}.png", view.rgb)
            write_label(root / f"gt/{CAMERA}/{stamp}.png", view.label)
            if options.labels:
                write_label(root / f"labels/{CAMERA}/{stamp}.png", view.label)
            label6 = ours10_to_offroad6(view.label)
            probs = simulate_semantics(label6, view.distance, rng, SegmenterNoise())
            np.save(root / f"semantics/{CAMERA}/{stamp}.npy", probs)
            stereo = stereo_points(view.depth, view.label, camera, rng, options.stereo_stride)
            np.save(root / f"stereo/{CAMERA}/{stamp}.npy", stereo)
            frame_pts = [scan.truth_world]
            frame_cls = [scan.truth_cls]
            frame_obj = [scan.truth_obj]
            water = view.label == WATER
            if water.any():
                # The water surface as the camera sees it (noise free), at the stereo stride.
                stride = options.stereo_stride
                sub = np.zeros_like(water)
                sub[::stride, ::stride] = True
                sel = water & sub & np.isfinite(view.distance)
                rays = camera.rays().reshape(height, width, 3)[sel]
                world = T_wc[:3, 3] + (rays * view.distance[sel][:, None]) @ T_wc[:3, :3].T
                frame_pts.append(world.astype(np.float32))
                frame_cls.append(np.full(len(world), WATER, np.uint8))
                frame_obj.append(np.full(len(world), -1, np.int32))
            counts.append(
                _voxel_counts(
                    np.concatenate(frame_pts),
                    np.concatenate(frame_cls),
                    np.concatenate(frame_obj),
                    options.voxel_size,
                )
            )
            if hazard is not None:
                seen = view.obj == hazard
                visible.append(int(seen.sum()))
                hazard_range.append(float(np.median(view.distance[seen])) if seen.any() else -1.0)
                on_hazard = scan.truth_obj == hazard
                for key in _close_voxels(
                    scan.truth_world[on_hazard],
                    view,
                    camera,
                    T_wc,
                    hazard,
                    options.voxel_size,
                    CLOSE_RANGE_M,
                ):
                    close_first.setdefault(key, k)
            if progress is not None:
                progress(k + 1, len(poses))

        gt = ground_truth_voxels(counts, options.voxel_size)
        gt.to_parquet(root / "gt_voxels.parquet", index=False)
        calibration = {
            "ontology": "offroad6",
            "cameras": {
                CAMERA: {
                    "width": width,
                    "height": height,
                    "K": [float(v) for v in camera.K],
                    "dist": [0.0] * 5,
                    "T_vehicle_camera": T_vc.tolist(),
                }
            },
            "lidars": {LIDAR: {"T_vehicle_lidar": T_vl.tolist()}},
            **({"camera_labels": dict(CAMERA_LABELS)} if options.labels else {}),
        }
        (root / "log.yaml").write_text(yaml.safe_dump(calibration, sort_keys=False))
        quats = np.array([_quaternion_xyzw(T[:3, :3]) for T in poses])
        table = pd.DataFrame(
            np.c_[poses[:, :3, 3], quats], columns=["x", "y", "z", "qx", "qy", "qz", "qw"]
        )
        table.insert(0, "stamp_ns", stamps)
        table.to_csv(root / "poses.csv", index=False, float_format="%.9g")
        meta = _scenario_yaml(scene, preset.name, seed, options, stamps, gt, visible, close_first)
        (root / "scenario.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return meta


def _close_voxels(
    points: np.ndarray,
    view,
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
    return [tuple(int(c) for c in key) for key in keys]


def _scenario_yaml(
    scene: Scenario,
    biome: str,
    seed: int,
    options: LogOptions,
    stamps: np.ndarray,
    gt: pd.DataFrame,
    visible: list[int],
    close_first: dict[tuple[int, int, int], int],
) -> dict:
    """The facts a map evaluation needs about the drive."""
    meta: dict = {
        "scenario": scene.name,
        "biome": biome,
        "seed": int(seed),
        "scans": int(len(stamps)),
        "rate_hz": float(options.rate_hz),
        "first_stamp_ns": int(stamps[0]),
        "last_stamp_ns": int(stamps[-1]),
        "ontology": "offroad6",
        "gt_voxels": {
            "path": "gt_voxels.parquet",
            "voxel_size": float(options.voxel_size),
            "voxels": int(len(gt)),
            "columns": {
                "class": "offroad6",
                "class_ours10": "ours10",
                "object_id": "world object (-1: terrain, water)",
            },
        },
        "options": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()
        },
    }
    meta.update(scene.meta)
    if "hazard" in meta:
        hazard_id = meta["hazard"]["object_id"]
        meta["hazard"]["voxels"] = int((gt["object_id"] == hazard_id).sum())
        if not close_first:
            raise RuntimeError("the popup hazard never came into close view (a scenario bug)")
        firsts = np.sort(np.fromiter(close_first.values(), int))
        # The close view: the scan by which half the hazard voxels that are ever seen close
        # up have been (the rock comes into view over a few scans, not in one).
        first = int(firsts[(len(firsts) - 1) // 2])
        reverse = int(scene.reverse_index)
        meta["hazard"]["close_range_m"] = CLOSE_RANGE_M
        meta["hazard"]["close_voxels"] = [
            [*key, scan] for key, scan in sorted(close_first.items(), key=lambda kv: (kv[1], kv[0]))
        ]
        meta["events"] = {
            "first_glimpse_scan": {"index": int(firsts[0]), "stamp_ns": int(stamps[firsts[0]])},
            "first_close_scan": {"index": first, "stamp_ns": int(stamps[first])},
            "reverse_scan": {"index": reverse, "stamp_ns": int(stamps[reverse])},
        }
        meta["hazard"]["visible_pixels"] = [int(v) for v in visible]
    return meta
