"""`fewshot synth log`: a simulated drive written as a log folder, with its ground truth.

The log (docs/formats.md, "The robot log") is written through
:class:`~fewshot_seg.formats.logs.writer.LogWriter`; the ground truth that makes a semantic
map measurable is the writer's sidecar files.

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
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import CameraModel
from fewshot_seg.formats.images import write_label
from fewshot_seg.formats.logs.log_yaml import LogCalibration
from fewshot_seg.formats.logs.point_labels import PointLabelSpec
from fewshot_seg.formats.logs.writer import LogWriter
from fewshot_seg.synth.biomes import WATER, get_biome
from fewshot_seg.synth.camera import PinholeCamera, Render, render, stereo_points
from fewshot_seg.synth.ground_truth import (
    close_voxels,
    ground_truth_voxels,
    voxel_counts,
    water_surface_points,
)
from fewshot_seg.synth.lidar import LidarModel, Scan, simulate_scan
from fewshot_seg.synth.noise import stream
from fewshot_seg.synth.scenarios import Scenario, make_scenario
from fewshot_seg.synth.segmenter_sim import SegmenterNoise, ours10_to_offroad6, simulate_semantics

CAMERA = "front"
LIDAR = "velodyne"
START_NS = 1_700_000_000_000_000_000
#: Significant digits of poses.csv (a simulated track needs no more; the survey's segment
#: joins are computed on the poses as written, so they are exact in the file).
POSE_DIGITS = 9
#: A hazard point is "seen at close range" when a beam hits it within this range of the
#: camera and the camera's pixel there shows the hazard (not the bush in front of it).
CLOSE_RANGE_M = 8.0

#: Camera pose in the vehicle frame: 0.3 m ahead, 1.5 m up, pitched 6 degrees down by
#: default (``LogOptions.camera_pitch_deg``).
CAMERA_PITCH_DEG = 6.0
_R_VEHICLE_CAMERA0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def vehicle_camera_transform(pitch_deg: float = CAMERA_PITCH_DEG) -> np.ndarray:
    """(4, 4) T_vehicle_camera of the front camera (OpenCV axes), ``pitch_deg`` down."""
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
CAMERA_LABELS = PointLabelSpec(ontology="ours10", remap="ours10")


def _pose_key(T_world_vehicle: np.ndarray) -> int:
    """A key of the pose (to the millimetre).

    The random stream of a frame is a function of where the vehicle is, so the same pose
    gives the same measurements. A vehicle standing still, or backing over its own track,
    sees what it saw before (as a deterministic segmenter would), rather than fresh noise
    that a closest-range rule would take as new evidence.
    """
    return zlib.crc32(np.round(T_world_vehicle[:3, :4] * 1000).astype(np.int64).tobytes())


def _quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(4,) (qx, qy, qz, qw) of a rotation about z (the vehicle stays level: yaw only)."""
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


@dataclass(frozen=True)
class Drive:
    """One simulated drive before it is driven: the world, the sensors and the track.

    Attributes:
        scene: the scenario (world, track, set pieces).
        camera: the front camera's intrinsics.
        lidar: the LiDAR model.
        T_vehicle_camera: (4, 4) camera pose in the vehicle frame.
        T_vehicle_lidar: (4, 4) LiDAR pose in the vehicle frame.
        poses: (N, 4, 4) vehicle poses in the world, one a scan.
        stamps: (N,) int64 scan stamps (ns) from ``START_NS`` at the scan rate.
    """

    scene: Scenario
    camera: PinholeCamera
    lidar: LidarModel
    T_vehicle_camera: np.ndarray
    T_vehicle_lidar: np.ndarray
    poses: np.ndarray
    stamps: np.ndarray

    def calibration(self, *, labels: bool) -> LogCalibration:
        """``log.yaml`` of the drive (``camera_labels`` declared when ``labels``)."""
        cam = self.camera
        K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=np.float64)
        model = CameraModel(CAMERA, cam.width, cam.height, K, np.zeros(5), self.T_vehicle_camera)
        return LogCalibration(
            "offroad6",
            {CAMERA: model},
            {LIDAR: self.T_vehicle_lidar},
            camera_labels=CAMERA_LABELS if labels else None,
        )

    def track(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) positions (m) and (N, 4) quaternions (qx, qy, qz, qw) of the poses."""
        quats = np.array([_quaternion_xyzw(T[:3, :3]) for T in self.poses])
        return self.poses[:, :3, 3], quats


def check_options(options: LogOptions) -> None:
    """Refuse options no drive can be simulated with.

    Raises:
        FewshotError: naming the command-line option at fault.
    """
    width, height = options.size
    if width < 16 or height < 16:
        raise FewshotError("--size", "the camera needs at least 16x16 pixels")
    if options.azimuth_steps < 8:
        raise FewshotError("--azimuth-steps", "must be >= 8")
    if not options.voxel_size > 0:
        raise FewshotError("--voxel-size", "must be a positive number of metres")
    if not -10.0 <= options.camera_pitch_deg <= 60.0:
        raise FewshotError("--camera-pitch", "must be between -10 and 60 degrees (down)")


def plan_drive(scenario: str, biome: str, *, seed: int, options: LogOptions) -> Drive:
    """Build the world and the track of a drive (nothing rendered yet).

    Raises:
        FewshotError: unknown scenario or biome, bad options.
    """
    preset = get_biome(biome)
    check_options(options)
    scene = make_scenario(scenario, preset, seed=seed, rate_hz=options.rate_hz)
    poses = scene.poses()
    dt_ns = int(round(1e9 / options.rate_hz))
    return Drive(
        scene=scene,
        camera=PinholeCamera.from_fov(*options.size, options.hfov_deg),
        lidar=LidarModel(azimuth_steps=options.azimuth_steps),
        T_vehicle_camera=vehicle_camera_transform(options.camera_pitch_deg),
        T_vehicle_lidar=vehicle_lidar_transform(),
        poses=poses,
        stamps=START_NS + dt_ns * np.arange(len(poses), dtype=np.int64),
    )


@dataclass(frozen=True)
class Frame:
    """What the sensors measure at one pose of a drive.

    Attributes:
        scan: the LiDAR scan (points in the lidar frame, noise-free truth in the world).
        view: the camera's render (RGB, ours10 labels, depth, object ids).
        semantics: (6, H, W) float16 simulated segmenter probabilities (offroad6).
        stereo: (M, 3) float32 stereo points in the camera frame (m).
        T_world_camera: (4, 4) the camera's pose in the world.
    """

    scan: Scan
    view: Render
    semantics: np.ndarray
    stereo: np.ndarray
    T_world_camera: np.ndarray


def simulate_frame(
    drive: Drive, *, scenario: str, seed: int, T_world_vehicle: np.ndarray, options: LogOptions
) -> Frame:
    """Measure one pose: the random stream is a function of the seed and the pose."""
    rng = stream(seed, f"log/{scenario}/pose", _pose_key(T_world_vehicle))
    scan = simulate_scan(
        drive.scene.world, drive.lidar, T_world_vehicle @ drive.T_vehicle_lidar, rng=rng
    )
    T_wc = T_world_vehicle @ drive.T_vehicle_camera
    view = render(drive.scene.world, drive.camera, T_wc, rng=rng)
    probs = simulate_semantics(
        ours10_to_offroad6(view.label), view.distance, rng=rng, noise=SegmenterNoise()
    )
    stereo = stereo_points(
        view.depth, view.label, drive.camera, rng=rng, stride=options.stereo_stride
    )
    return Frame(scan, view, probs, stereo, T_wc)


def write_frame(log: LogWriter, frame: Frame, stamp: int, *, labels: bool) -> None:
    """Write one frame's sensor files (and its dense ground truth, ``gt/``) into the log."""
    log.write_scan(LIDAR, stamp, frame.scan.points)
    log.write_image(CAMERA, stamp, frame.view.rgb)
    write_label(log.sidecar(f"gt/{CAMERA}/{int(stamp)}.png"), frame.view.label)
    if labels:
        log.write_camera_label(CAMERA, stamp, frame.view.label)
    log.write_semantics(CAMERA, stamp, frame.semantics)
    log.write_stereo(CAMERA, stamp, frame.stereo)


def frame_voxel_counts(frame: Frame, camera: PinholeCamera, options: LogOptions) -> pd.DataFrame:
    """Points per (voxel, ours10 class, object) of one frame's ground truth.

    The ground truth is the LiDAR's noise-free surface points and the camera-visible water
    surface.
    """
    scan = frame.scan
    water = water_surface_points(
        frame.view, camera, frame.T_world_camera, stride=options.stereo_stride
    )
    return voxel_counts(
        np.concatenate([scan.truth_world, water]),
        np.concatenate([scan.truth_cls, np.full(len(water), WATER, np.uint8)]),
        np.concatenate([scan.truth_obj, np.full(len(water), -1, np.int32)]),
        size=options.voxel_size,
    )


@dataclass
class DriveRecord:
    """What driving leaves for ``scenario.yaml``.

    Attributes:
        counts: per-frame voxel counts of the ground truth (empty when not asked for).
        visible: hazard pixels in view per scan (scenarios with a hazard).
        close_first: hazard voxel -> first scan index it was seen close up.
    """

    counts: list[pd.DataFrame] = field(default_factory=list)
    visible: list[int] = field(default_factory=list)
    close_first: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def track_hazard(
        self, frame: Frame, index: int, *, hazard: int, drive: Drive, voxel: float
    ) -> None:
        """Record how much of the hazard scan ``index`` shows, and how close."""
        view, scan = frame.view, frame.scan
        seen = view.obj == hazard
        self.visible.append(int(seen.sum()))
        on_hazard = scan.truth_obj == hazard
        for key in close_voxels(
            scan.truth_world[on_hazard],
            view=view,
            camera=drive.camera,
            T_world_camera=frame.T_world_camera,
            hazard=hazard,
            voxel_size=voxel,
            max_range=CLOSE_RANGE_M,
        ):
            self.close_first.setdefault(key, index)


def drive_into(
    log: LogWriter,
    drive: Drive,
    *,
    scenario: str,
    seed: int,
    options: LogOptions,
    stamps: np.ndarray,
    ground_truth: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> DriveRecord:
    """Simulate every scan of ``drive`` and write its frames into ``log``.

    Poses are the caller's to add (a survey shifts them).

    Args:
        log: the open writer.
        drive: the planned drive.
        scenario: its scenario name (keys the random streams).
        seed: its seed.
        options: sensor options.
        stamps: (N,) int64 stamps (ns) of the scans: the drive's own, or shifted.
        ground_truth: also count the ground-truth voxels (``DriveRecord.counts``).
        progress: called as ``progress(scans done, scans of the drive)``.
    """
    hazard = drive.scene.meta.get("hazard", {}).get("object_id")
    record = DriveRecord()
    for k, (stamp, T_wv) in enumerate(zip(stamps, drive.poses, strict=True)):
        frame = simulate_frame(
            drive, scenario=scenario, seed=seed, T_world_vehicle=T_wv, options=options
        )
        write_frame(log, frame, int(stamp), labels=options.labels)
        if ground_truth:
            record.counts.append(frame_voxel_counts(frame, drive.camera, options))
        if hazard is not None:
            record.track_hazard(frame, k, hazard=hazard, drive=drive, voxel=options.voxel_size)
        if progress is not None:
            progress(k + 1, len(drive.poses))
    return record


def write_synth_log(
    out: str | os.PathLike[str],
    *,
    scenario: str,
    biome: str,
    seed: int,
    options: LogOptions = LogOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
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
    drive = plan_drive(scenario, biome, seed=seed, options=options)
    with LogWriter(out, overwrite=overwrite, pose_digits=POSE_DIGITS) as log:
        log.calibration = drive.calibration(labels=options.labels)
        record = drive_into(
            log,
            drive,
            scenario=scenario,
            seed=seed,
            options=options,
            stamps=drive.stamps,
            progress=progress,
        )
        log.add_poses(drive.stamps, *drive.track())
        gt = ground_truth_voxels(record.counts, options.voxel_size)
        gt.to_parquet(log.sidecar("gt_voxels.parquet"), index=False)
        meta = _scenario_yaml(drive, get_biome(biome).name, seed, options, gt, record)
        log.sidecar("scenario.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return meta


def hazard_events(
    scene: Scenario, stamps: np.ndarray, close_first: dict[tuple[int, int, int], int]
) -> dict[str, dict[str, int]]:
    """The scans of a popup that matter: first glimpse, close view and reverse.

    The close view is the scan by which half the hazard voxels that are ever seen close up
    have been (the rock comes into view over a few scans, not in one).

    Raises:
        RuntimeError: the hazard never came into close view, or no reverse (scenario bugs).
    """
    if not close_first:
        raise RuntimeError("the popup hazard never came into close view (a scenario bug)")
    if scene.reverse_index is None:
        raise RuntimeError("a hazard scenario without a reverse (a scenario bug)")
    firsts = np.sort(np.fromiter(close_first.values(), int))
    first = int(firsts[(len(firsts) - 1) // 2])
    reverse = int(scene.reverse_index)
    return {
        "first_glimpse_scan": {"index": int(firsts[0]), "stamp_ns": int(stamps[firsts[0]])},
        "first_close_scan": {"index": first, "stamp_ns": int(stamps[first])},
        "reverse_scan": {"index": reverse, "stamp_ns": int(stamps[reverse])},
    }


def drive_totals(seed: int, stamps: np.ndarray, options: LogOptions) -> dict[str, Any]:
    """The seed, scans, rate and stamp span of a drive (or survey), for ``scenario.yaml``."""
    return {
        "seed": int(seed),
        "scans": int(len(stamps)),
        "rate_hz": float(options.rate_hz),
        "first_stamp_ns": int(stamps[0]),
        "last_stamp_ns": int(stamps[-1]),
        "ontology": "offroad6",
    }


def options_yaml(options: LogOptions) -> dict[str, Any]:
    """The options as ``scenario.yaml`` records them (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()}


def _scenario_yaml(
    drive: Drive,
    biome: str,
    seed: int,
    options: LogOptions,
    gt: pd.DataFrame,
    record: DriveRecord,
) -> dict[str, Any]:
    """The facts a map evaluation needs about the drive."""
    scene, stamps = drive.scene, drive.stamps
    meta: dict[str, Any] = {
        "scenario": scene.name,
        "biome": biome,
        **drive_totals(seed, stamps, options),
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
        "options": options_yaml(options),
    }
    meta.update(scene.meta)
    if "hazard" in meta:
        hazard_id = meta["hazard"]["object_id"]
        meta["hazard"]["voxels"] = int((gt["object_id"] == hazard_id).sum())
        events = hazard_events(scene, stamps, record.close_first)
        meta["hazard"]["close_range_m"] = CLOSE_RANGE_M
        meta["hazard"]["close_voxels"] = [
            [*key, scan]
            for key, scan in sorted(record.close_first.items(), key=lambda kv: (kv[1], kv[0]))
        ]
        meta["events"] = events
        meta["hazard"]["visible_pixels"] = [int(v) for v in record.visible]
    return meta
