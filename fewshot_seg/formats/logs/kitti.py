"""SemanticKITTI-style sequence folder -> log folder (`fewshot convert-log kitti SEQ DST`).

Reads a sequence in the layout of KITTI odometry / SemanticKITTI (``sequences/<nn>/``):

- ``velodyne/<frame>.bin``: scans, float32 x, y, z, intensity in the LiDAR frame;
- ``labels/<frame>.label`` (optional): uint32 per point, low 16 bits the class id;
- ``image_2/<frame>.png``: the left colour camera (another folder with ``camera.folder``);
- ``times.txt``: one time (s from the sequence start) per frame;
- ``poses.txt``: one 3x4 row-major [R|t] per frame, the pose of camera 0 in the frame of
  camera 0 at the first scan;
- ``calib.txt``: ``P0:`` .. ``P3:`` (3x4 projection matrices of the rectified cameras) and
  ``Tr:`` (3x4, LiDAR -> camera 0).

As the SemanticKITTI tools do, the LiDAR's pose is ``Tr^-1 · pose · Tr`` (the world is the
LiDAR frame of the first scan), and the vehicle frame is the LiDAR's. ``P_i = K [I | K^-1 p]``
is camera i's projection of camera-0 coordinates, so its pose in camera 0 is a pure
translation ``-K^-1 p`` and ``T_vehicle_camera = Tr^-1 · T_cam0_cam_i``. What the format does
not state comes from a small YAML (``--config``, see ``configs/mapping/kitti.yaml``): the
camera's distortion (0 for KITTI's rectified images), the map's ontology and the ontology and
remap of the label ids.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
import pydantic

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.configs import read_yaml_mapping, resolve_beside, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import CameraModel, check_rigid, quaternion_from_transform
from fewshot_seg.core.schema import Name, Schema, SchemaT, null_as, validate
from fewshot_seg.formats.logs.files import check_image_file, scan_points
from fewshot_seg.formats.logs.folder import read_scan
from fewshot_seg.formats.logs.log_yaml import LogCalibration
from fewshot_seg.formats.logs.point_labels import (
    PointLabelSpec,
    check_label_file,
    label_remap,
    read_point_labels,
)
from fewshot_seg.formats.logs.writer import LogWriter

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Remap

_FRAME = re.compile(r"^\d+$")


class KittiCamera(Schema):
    """``camera:`` of the KITTI converter config.

    Attributes:
        folder: the sequence's image folder (``image_2``).
        projection: its ``calib.txt`` key; None: ``P<digit>`` from the folder name
            (``P2`` when the name ends in no digit).
        name: the camera's name in the log; None: ``folder``.
        width: the images' width (pixels), checked against them when given.
        height: the images' height (pixels), checked against them when given.
        dist: OpenCV ``[k1, k2, p1, p2, k3]`` (0 for KITTI's rectified images).
    """

    folder: Name = "image_2"
    projection: Name | None = None
    name: Name | None = None
    width: Annotated[int, pydantic.Field(gt=0)] | None = None
    height: Annotated[int, pydantic.Field(gt=0)] | None = None
    dist: Annotated[list[float], pydantic.Field(min_length=5, max_length=5)] = [0.0] * 5

    @property
    def projection_key(self) -> str:
        """The ``calib.txt`` row of this camera."""
        if self.projection is not None:
            return self.projection
        return f"P{self.folder[-1]}" if self.folder[-1:].isdigit() else "P2"


class KittiConfig(Schema):
    """The KITTI converter config (``configs/mapping/kitti.yaml``).

    What the format does not state.

    Attributes:
        camera: which image folder, and its distortion.
        lidar: the lidar's name in the log.
        ontology: the map's ontology (``log.yaml``'s ``ontology``).
        start_ns: the stamp (ns) of ``times.txt``'s 0 s.
        lidar_labels: the ontology and remap of ``labels/*.label`` (required with labels).
    """

    camera: KittiCamera = KittiCamera()
    lidar: Name = "velodyne"
    ontology: Name = "offroad6"
    start_ns: Annotated[int, pydantic.Field(ge=0)] = 0
    lidar_labels: PointLabelSpec | None = None

    _empty_camera = null_as(dict, "camera")


def _load_numbers(path: Path, ndmin: Literal[1, 2], expected: str) -> np.ndarray:
    """``np.loadtxt`` of a text file of numbers; failures name the file and ``expected``."""
    try:
        return np.loadtxt(path, dtype=np.float64, ndmin=ndmin)
    except FileNotFoundError:
        raise FewshotError(path, f"no such file ({expected})") from None
    except ValueError as exc:
        raise FewshotError(path, f"expected {expected}: {exc}") from None


def read_kitti_poses(path: Path) -> np.ndarray:
    """``poses.txt`` -> (N, 4, 4) float64, one per line.

    Raises:
        FewshotError: no such file, not 12 numbers a line, a non-rigid pose.
    """
    rows = _load_numbers(path, 2, "KITTI poses, 12 numbers a line")
    if rows.shape[1] != 12:
        raise FewshotError(path, f"expected 12 numbers a line, got {rows.shape[1]}")
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3, :] = rows.reshape(-1, 3, 4)
    for i, T in enumerate(out):
        check_rigid(T, str(path), f"pose on line {i + 1}")
    return out


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """``calib.txt`` -> key (``P0``, ``Tr``, ...) -> (3, 4) float64 matrix.

    Raises:
        FewshotError: no such file, a line that is not ``KEY: 12 numbers``.
    """
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    out: dict[str, np.ndarray] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, values = line.partition(":")
        try:
            matrix = np.array(values.split(), dtype=np.float64)
        except ValueError:
            matrix = np.zeros(0)
        if not sep or matrix.shape != (12,) or not np.isfinite(matrix).all():
            raise FewshotError(path, f"line {number}: expected 'KEY: 12 numbers' (a 3x4 matrix)")
        out[key.strip()] = matrix.reshape(3, 4)
    return out


def lidar_poses(poses: np.ndarray, calib: dict[str, np.ndarray], where: Path) -> np.ndarray:
    """Camera-0 poses of ``poses.txt`` -> LiDAR poses (N, 4, 4), ``Tr^-1 · pose · Tr``.

    Without a ``Tr`` entry the poses are taken as the LiDAR's already.
    """
    if "Tr" not in calib:
        return poses
    Tr = check_rigid(np.vstack([calib["Tr"], [0, 0, 0, 1]]), str(where), "Tr")
    in_lidar: np.ndarray = np.linalg.inv(Tr) @ poses @ Tr
    return in_lidar


def camera_from_projection(
    P: np.ndarray, Tr: np.ndarray, *, where: Path, key: str
) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), T_lidar_camera (4, 4)) of a rectified camera from its ``P`` and ``Tr``.

    Raises:
        FewshotError: ``P``'s left 3x3 block is not an intrinsic matrix.
    """
    K = P[:, :3]
    if not (np.allclose(K[1, 0], 0) and np.allclose(K[2], [0, 0, 1]) and min(K[0, 0], K[1, 1]) > 0):
        raise FewshotError(where, f"{key}: the left 3x3 block is not [[fx,s,cx],[0,fy,cy],[0,0,1]]")
    T_cam_cam0 = np.eye(4)
    T_cam_cam0[:3, 3] = np.linalg.solve(K, P[:, 3])
    T_cam0_lidar = check_rigid(np.vstack([Tr, [0, 0, 0, 1]]), str(where), "Tr")
    return K, np.linalg.inv(T_cam0_lidar) @ np.linalg.inv(T_cam_cam0)


def _frames(folder: Path, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    return {
        int(p.stem): p
        for p in folder.iterdir()
        if p.suffix.lower() == suffix and _FRAME.match(p.stem)
    }


def check_sequence_files(
    scans: dict[int, Path], labels: dict[int, Path], images: list[Path]
) -> tuple[int, int]:
    """Check every scan, label and image file of a sequence against its format.

    From the files' sizes (and the images' headers and ends) alone, before anything is read
    or written (:mod:`fewshot_seg.formats.logs.files`), in that order: a truncated scan is
    the scan's fault, not its labels'.

    Args:
        scans: frame -> ``.bin`` scan.
        labels: frame -> ``.label`` file (each needs a scan of its frame).
        images: the camera's images (at least one), the first one first: all must have its
            size.

    Returns:
        The images' (width, height).

    Raises:
        FewshotError: naming the file at fault, with its size.
    """
    for _, path in sorted(scans.items()):
        scan_points(path)
    for frame, path in sorted(labels.items()):
        if frame not in scans:
            raise FewshotError(path, f"no scan of frame {frame} for these labels")
        check_label_file(path, scans[frame])
    size = check_image_file(images[0])
    for path in images[1:]:
        check_image_file(path, size)
    return size


def copy_point_labels(
    log: LogWriter,
    *,
    lidar: str,
    labels: dict[int, Path],
    scans: dict[int, Path],
    stamp_of: Callable[[int], int],
    remap: Remap,
) -> int:
    """Copy checked ``.label`` files into ``lidar_labels/<lidar>/``; returns how many.

    Each must have a scan of its frame, one label per point of it
    (:func:`check_sequence_files` checks both first), and only ids in a row of ``remap``
    (the file is named otherwise).
    """
    for frame, path in sorted(labels.items()):
        points = scan_points(scans[frame])
        remap.apply(read_point_labels(path, points), path)
        log.write_point_labels(lidar, stamp_of(frame), path.read_bytes())
    return len(labels)


def _read_times(path: Path, count: int) -> np.ndarray:
    times = _load_numbers(path, 1, "one time (s) a line")
    if times.ndim != 1 or len(times) < count or not np.isfinite(times).all():
        raise FewshotError(path, f"{times.size} times, but the sequence has {count} frames")
    if (np.diff(times) <= 0).any():
        raise FewshotError(path, "times do not strictly increase")
    return times


def open_sequence(
    seq: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    config: str | os.PathLike[str],
    *,
    schema: type[SchemaT],
) -> tuple[Path, Path, SchemaT]:
    """Check a release sequence folder and read its converter config.

    The config is a name in ``configs/mapping/`` or a path; a ``dst`` over either input is
    refused.

    Returns:
        (the sequence folder, the config's path, the config checked against ``schema``).

    Raises:
        FewshotError: no such folder or config; a config the schema refuses (naming the key
            path); ``dst`` is, holds or lies inside an input.
    """
    seq = Path(seq)
    if not seq.is_dir():
        raise FewshotError(seq, "no such sequence folder")
    cfg_path = resolve_config("mapping", config)
    refuse_output_inside_inputs(dst, [seq, cfg_path])
    return seq, cfg_path, validate(schema, read_yaml_mapping(cfg_path), cfg_path)


def _camera(
    cam_cfg: KittiCamera,
    cfg_path: Path,
    calib: dict[str, np.ndarray],
    calib_path: Path,
    size: tuple[int, int],
) -> CameraModel:
    """The log camera: K and pose from ``calib.txt``, ``size`` from the images.

    Raises:
        FewshotError: a ``P`` row that is no projection, a size other than the config
            states.
    """
    key = cam_cfg.projection_key
    K, T_lidar_camera = camera_from_projection(calib[key], calib["Tr"], where=calib_path, key=key)
    width, height = size
    stated = (cam_cfg.width, cam_cfg.height)
    if stated != (None, None) and stated != (width, height):
        raise FewshotError(
            cfg_path, f"camera size {stated[0]}x{stated[1]} differs from the images' "
            f"{width}x{height}",
        )  # fmt: skip
    name = cam_cfg.name or cam_cfg.folder
    dist = np.asarray(cam_cfg.dist, dtype=np.float64)
    return CameraModel(name, width, height, K, dist, T_lidar_camera)


def convert_kitti(
    seq: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    config: str | os.PathLike[str] = "kitti",
    *,
    overwrite: bool = False,
) -> int:
    """Convert a SemanticKITTI-style sequence folder into a log folder; returns the scans.

    Args:
        seq: the sequence folder (``velodyne/``, ``poses.txt``, ``calib.txt``, ...).
        dst: the log folder to write.
        config: the YAML of what the format does not state (name or path).
        overwrite: replace an existing ``dst``.

    An ontology or remap the config gives by path is copied into the log
    (:meth:`LogWriter.config_reference`), so the log reads on another machine.

    Raises:
        FewshotError: a missing folder or file, bad calibration, malformed poses or times,
            a scan, label or image file that is not of its format's size, labels that do not
            match their scans or whose ontology is not named.
    """
    from fewshot_seg.core.ontology import load_ontology

    seq, cfg_path, cfg = open_sequence(seq, dst, config, schema=KittiConfig)
    cam_cfg = cfg.camera
    folder, key = cam_cfg.folder, cam_cfg.projection_key
    scans_dir, labels_dir, images_dir = seq / "velodyne", seq / "labels", seq / folder
    scans = _frames(scans_dir, ".bin")
    if not scans:
        raise FewshotError(scans_dir, "no scans (<frame>.bin)")
    images = {**_frames(images_dir, ".png"), **_frames(images_dir, ".jpg")}
    labels = _frames(labels_dir, ".label")
    spec: PointLabelSpec | None = cfg.lidar_labels
    ontology = load_ontology(resolve_beside(cfg.ontology, cfg_path))
    if labels and spec is None:
        raise FewshotError(
            cfg_path, f"{labels_dir} has labels, but no 'lidar_labels: {{ontology: ...}}' names "
            "the ontology of their ids",
        )  # fmt: skip
    remap = (
        label_remap(spec.beside(cfg_path), ontology, where=cfg_path) if labels and spec else None
    )
    if not images:
        raise FewshotError(images_dir, "no images (<frame>.png or .jpg)")
    size = check_sequence_files(scans, labels, [images[f] for f in sorted(images)])
    calib = read_kitti_calib(seq / "calib.txt")
    for needed in ("Tr", key):
        if needed not in calib:
            raise FewshotError(seq / "calib.txt", f"no '{needed}:' line")
    frames = sorted(scans)
    poses = lidar_poses(read_kitti_poses(seq / "poses.txt"), calib, seq / "calib.txt")
    if frames[-1] >= len(poses):
        raise FewshotError(
            seq / "poses.txt", f"{len(poses)} poses, but there is a scan numbered {frames[-1]}"
        )
    times = _read_times(seq / "times.txt", max(frames[-1], max(images, default=0)) + 1)
    t0 = cfg.start_ns
    stamps = t0 + np.round(times * 1e9).astype(np.int64)
    camera = _camera(cam_cfg, cfg_path, calib, seq / "calib.txt", size)
    camera_name, lidar_name = camera.name, cfg.lidar
    with LogWriter(dst, overwrite=overwrite) as log:
        log.calibration = LogCalibration(
            log.config_reference("ontologies", cfg.ontology, cfg_path),
            {camera_name: camera},
            {lidar_name: np.eye(4)},
            log.label_spec_reference(spec, cfg_path) if labels and spec else None,
        )
        for frame in frames:
            log.write_scan(lidar_name, int(stamps[frame]), read_scan(scans[frame]))
            T = poses[frame]
            log.add_pose(int(stamps[frame]), T[:3, 3], quaternion_from_transform(T))
        for frame, path in sorted(images.items()):
            log.write_image_bytes(
                camera_name, int(stamps[frame]), path.read_bytes(), suffix=path.suffix.lower()
            )
        if remap is not None:
            copy_point_labels(
                log,
                lidar=lidar_name,
                labels=labels,
                scans=scans,
                stamp_of=lambda f: int(stamps[f]),
                remap=remap,
            )
    return len(frames)
