"""RELLIS-3D sequence or frame folder -> log folder (`fewshot convert-log rellis SEQ DST`).

Reads a sequence of the release (``Rellis-3D/<seq>/``):

- ``os1_cloud_node_kitti_bin/<frame>.bin``: Ouster OS1 scans, float32 x, y, z, intensity;
- ``os1_cloud_node_semantickitti_label_id/<frame>.label`` (optional): the scans' point labels
  (uint32 a point, low 16 bits the RELLIS id), copied to ``lidar_labels/``;
- ``pylon_camera_node/frame<frame>-<sec>_<ms>.jpg``: the camera images, stamped in the name;
- ``pylon_camera_node_label_id/*.png`` (optional): raw label ids, for ``labels_as_semantics``;
- ``poses.txt``: one KITTI 3x4 row-major [R|t] per scan (row = frame number), the LiDAR's pose;
  a file with exactly one row per scan present (a cut-out) is read in frame order instead;
- ``calib.txt`` (optional, SemanticKITTI layout): with a ``Tr:`` row, poses are composed as
  the SemanticKITTI tools do, ``Tr^-1 · pose · Tr`` (a no-op for the identity);
- ``camera_info.txt`` ("fx fy cx cy") and ``transforms.yaml`` (from the release's calibration
  archives), whose ``os1_cloud_node-pylon_camera_node`` transform is the camera's pose in the
  LiDAR frame: the RELLIS tools invert it to project, so it is ``T_vehicle_camera`` here with
  the vehicle frame = the OS1 frame.

or a single synchronised frame as ``utils/example`` of the release ships it: the files
``<frame>.bin``, ``frame<frame>-<stamp>.jpg`` (and its label ``.png``), ``<frame>.label``,
``camera_info.txt`` and ``transforms.yaml`` side by side; without ``poses.txt`` its pose is
the identity (the map is in the scan's own frame).

Lens distortion is in no data file: it comes from ``configs/mapping/rellis.yaml``. A scan's
stamp is the stamp of the image with its frame number (the image is about 21 ms earlier, well
within ``max_dt``); frames without an image get a stamp from a straight-line fit of stamp
against frame number.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import pydantic

from fewshot_seg.core.configs import read_yaml_mapping, resolve_beside
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import (
    CameraModel,
    quaternion_from_transform,
    transform_from_quaternion,
)
from fewshot_seg.core.schema import Name, Schema, validate
from fewshot_seg.formats.logs.folder import read_scan
from fewshot_seg.formats.logs.kitti import (
    check_sequence_files,
    copy_point_labels,
    lidar_poses,
    open_sequence,
    read_kitti_calib,
    read_kitti_poses,
)
from fewshot_seg.formats.logs.log_yaml import LogCalibration
from fewshot_seg.formats.logs.point_labels import PointLabelSpec, label_remap
from fewshot_seg.formats.logs.writer import LogWriter

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Remap

_IMAGE_NAME = re.compile(r"^frame(\d+)-(\d+)_(\d+)$")


class RellisConfig(Schema):
    """The RELLIS-3D converter config (``configs/mapping/rellis.yaml``).

    The calibration that is in none of the release's data files.

    Attributes:
        camera: the camera's name in the log.
        lidar: the lidar's name in the log.
        dist: the camera's OpenCV ``[k1, k2, p1, p2, k3]``.
        transform_key: the entry of ``transforms.yaml`` that is the camera's pose in the
            LiDAR frame.
        ontology: the map's ontology (``log.yaml``'s ``ontology``).
        remap: the remap of the image label ids to ``ontology`` (``--labels-as-semantics``).
        lidar_labels: the ontology and remap of the scans' ``.label`` files (required when
            the sequence has them).
    """

    camera: Name = "pylon_camera_node"
    lidar: Name = "os1"
    dist: Annotated[list[float], pydantic.Field(min_length=5, max_length=5)]
    transform_key: Name
    ontology: Name = "offroad6"
    remap: Name = "rellis"
    lidar_labels: PointLabelSpec | None = None


class _Quaternion(Schema):
    w: float
    x: float
    y: float
    z: float


class _Translation(Schema):
    x: float
    y: float
    z: float


class RellisTransform(Schema):
    """One entry of a RELLIS ``transforms.yaml``: rotation ``q`` and translation ``t`` (m)."""

    q: _Quaternion
    t: _Translation


def image_stamp(name: str) -> tuple[int, int] | None:
    """(frame number, stamp ns) of ``frame000104-1581624663_149``; None for other names."""
    match = _IMAGE_NAME.match(name)
    if match is None:
        return None
    frame, sec, frac = match.groups()
    return int(frame), int(sec) * 10**9 + int(frac.ljust(9, "0")[:9])


def read_camera_info(path: Path) -> np.ndarray:
    """``camera_info.txt`` -> (3, 3) K."""
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except ValueError:
        raise FewshotError(path, "expected four numbers: fx fy cx cy") from None
    if values.shape != (4,) or not np.isfinite(values).all() or (values[:2] <= 0).any():
        raise FewshotError(path, "expected four numbers: fx fy cx cy (fx, fy > 0)")
    fx, fy, cx, cy = values
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def read_rellis_transform(path: Path, key: str) -> np.ndarray:
    """The 4x4 transform ``key`` of a RELLIS ``transforms.yaml`` (q: w x y z, t: x y z)."""
    data = read_yaml_mapping(path)
    if key not in data:
        raise FewshotError(path, f"no '{key}' (expected q: {{w, x, y, z}} and t: {{x, y, z}})")
    # The release's file holds other transforms too: only this entry is checked.
    entry = validate(RellisTransform, data[key], path, prefix=key)
    q, t = entry.q, entry.t
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    trans = np.array([t.x, t.y, t.z], dtype=np.float64)
    if not np.isfinite(quat).all() or not np.isfinite(trans).all() or np.linalg.norm(quat) < 1e-6:
        raise FewshotError(path, f"'{key}': non-finite or zero quaternion")
    return transform_from_quaternion(quat / np.linalg.norm(quat), trans)


def label_semantics(label_ids: np.ndarray, remap: Remap, where: Path) -> np.ndarray:
    """(C, H, W) float16 one-hot probabilities of a raw label image; NaN where ignored."""
    target = remap.apply(label_ids, where)
    num = len(remap.target)
    probs: np.ndarray = (np.arange(num)[:, None, None] == target[None]).astype(np.float16)
    probs[:, target == 255] = np.nan
    return probs


@dataclass(frozen=True)
class RellisLayout:
    """Where the files of a RELLIS-3D sequence (or single frame) folder are.

    Attributes:
        scans: frame -> ``.bin`` scan.
        images: frame -> (stamp ns, image).
        image_labels: folder of the image label ``.png`` files (same stem as the image).
        point_labels: frame -> ``.label`` file.
        single_frame: the flat layout of one synchronised frame.
    """

    scans: dict[int, Path]
    images: dict[int, tuple[int, Path]]
    image_labels: Path
    point_labels: dict[int, Path]
    single_frame: bool


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    return {int(p.stem): p for p in folder.glob(f"*{suffix}") if p.stem.isdigit()}


def find_layout(seq: Path) -> RellisLayout:
    """The release layout (sub-folders) or the flat layout of one synchronised frame.

    Raises:
        FewshotError: no scans or no images in either layout.
    """
    scans_dir = seq / "os1_cloud_node_kitti_bin"
    single = not scans_dir.is_dir()
    if single and not _numbered(seq, ".bin"):
        raise FewshotError(
            scans_dir, "no such folder (and no <frame>.bin of a single synchronised frame)"
        )
    scans = _numbered(seq if single else scans_dir, ".bin")
    if not scans:
        raise FewshotError(scans_dir, "no scans (<frame>.bin)")
    images_dir = seq if single else seq / "pylon_camera_node"
    if not images_dir.is_dir():
        raise FewshotError(images_dir, "no such folder")
    suffixes = (".jpg",) if single else (".jpg", ".png")  # flat: the .png is the label
    images: dict[int, tuple[int, Path]] = {}
    for p in images_dir.iterdir():
        parsed = image_stamp(p.stem)
        if parsed is not None and p.suffix.lower() in suffixes:
            images[parsed[0]] = (parsed[1], p)
    if not images:
        raise FewshotError(images_dir, "no images named frame<frame>-<sec>_<ms>.jpg")
    labels_dir = seq / "os1_cloud_node_semantickitti_label_id"
    point_labels = _numbered(labels_dir, ".label") or (_numbered(seq, ".label") if single else {})
    image_labels = seq if single else seq / "pylon_camera_node_label_id"
    return RellisLayout(scans, images, image_labels, point_labels, single)


def scan_poses(seq: Path, layout: RellisLayout) -> dict[int, np.ndarray]:
    """Frame -> (4, 4) LiDAR pose from ``poses.txt`` (and ``calib.txt``'s ``Tr``).

    Row = frame number when the file has a row for the highest frame; a file with exactly one
    row per scan present is read in frame order; a single frame without ``poses.txt`` is at
    the identity.

    Raises:
        FewshotError: no ``poses.txt`` for a sequence, or a row count that fits neither rule.
    """
    frames = sorted(layout.scans)
    path = seq / "poses.txt"
    if not path.is_file() and layout.single_frame and len(frames) == 1:
        return {frames[0]: np.eye(4)}
    poses = read_kitti_poses(path)
    calib_path = seq / "calib.txt"
    if calib_path.is_file():
        poses = lidar_poses(poses, read_kitti_calib(calib_path), calib_path)
    if len(poses) > frames[-1]:
        return {f: poses[f] for f in frames}
    if len(poses) == len(frames):
        return dict(zip(frames, poses, strict=True))
    raise FewshotError(
        path,
        f"{len(poses)} poses: neither one a frame up to the scan numbered {frames[-1]} nor "
        f"one for each of the {len(frames)} scans",
    )


def convert_rellis(
    seq: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    labels_as_semantics: bool = False,
    config: str | os.PathLike[str] = "rellis",
    overwrite: bool = False,
) -> int:
    """Convert a RELLIS-3D sequence (or single frame) folder; returns the scans written.

    An ontology or remap the config gives by path is copied into the log
    (:meth:`LogWriter.config_reference`), so the log reads on another machine.

    Raises:
        FewshotError: a missing folder or file, bad calibration, malformed poses, a scan,
            label or image file that is not of its format's size, point labels that do not
            match their scans.
    """
    from fewshot_seg.core.ontology import load_ontology, load_remap
    from fewshot_seg.formats.images import read_label

    seq, cfg_path, cfg = open_sequence(seq, dst, config, schema=RellisConfig)
    layout = find_layout(seq)
    scans, images = layout.scans, layout.images
    size = check_sequence_files(scans, layout.point_labels, [images[f][1] for f in sorted(images)])
    K = read_camera_info(seq / "camera_info.txt")
    T_lidar_camera = read_rellis_transform(seq / "transforms.yaml", cfg.transform_key)
    poses = scan_poses(seq, layout)
    frames = np.array(sorted(images))
    stamps = np.array([images[f][0] for f in frames], dtype=np.int64)
    if len(frames) >= 2:
        slope, intercept = np.polyfit(frames, (stamps - stamps[0]) * 1e-9, 1)
    else:
        slope, intercept = 0.1, -0.1 * frames[0]  # one frame: RELLIS scans at 10 Hz

    def scan_stamp(frame: int) -> int:
        if frame in images:
            return images[frame][0]
        return int(stamps[0] + round((slope * frame + intercept) * 1e9))

    width, height = size
    camera_name, lidar_name = cfg.camera, cfg.lidar
    camera = CameraModel(camera_name, width, height, K, np.asarray(cfg.dist, float), T_lidar_camera)
    ontology = load_ontology(resolve_beside(cfg.ontology, cfg_path))
    remap = load_remap(resolve_beside(cfg.remap, cfg_path)) if labels_as_semantics else None
    label_dir = layout.image_labels
    if labels_as_semantics and not label_dir.is_dir():
        raise FewshotError(label_dir, "no such folder (needed by --labels-as-semantics)")
    spec = cfg.lidar_labels if layout.point_labels else None
    if layout.point_labels and spec is None:
        raise FewshotError(
            cfg_path, "the sequence has point labels, but no 'lidar_labels: {ontology: ...}' "
            "names the ontology of their ids",
        )  # fmt: skip
    point_remap = label_remap(spec.beside(cfg_path), ontology, where=cfg_path) if spec else None
    with LogWriter(dst, overwrite=overwrite) as log:
        log.calibration = LogCalibration(
            log.config_reference("ontologies", cfg.ontology, cfg_path),
            {camera_name: camera},
            {lidar_name: np.eye(4)},
            log.label_spec_reference(spec, cfg_path) if spec else None,
        )
        for frame, path in sorted(scans.items()):
            stamp = scan_stamp(frame)
            log.write_scan(lidar_name, stamp, read_scan(path))
            T = poses[frame]
            log.add_pose(stamp, T[:3, 3], quaternion_from_transform(T))
        for _, (stamp, path) in sorted(images.items()):
            log.write_image_bytes(camera_name, stamp, path.read_bytes(), suffix=path.suffix.lower())
            if remap is not None:
                label_path = label_dir / f"{path.stem}.png"
                if label_path.is_file():
                    log.write_semantics(
                        camera_name,
                        stamp,
                        label_semantics(read_label(label_path), remap, label_path),
                    )
        if point_remap is not None:
            copy_point_labels(
                log,
                lidar=lidar_name,
                labels=layout.point_labels,
                scans=scans,
                stamp_of=scan_stamp,
                remap=point_remap,
            )
    return len(scans)
