"""The robot log folder (DESIGN section 8): reading it lazily, and writing one atomically.

```
LOG/
  log.yaml                          # ontology + calibration
  poses.csv                         # stamp_ns,x,y,z,qx,qy,qz,qw (vehicle pose in the world)
  lidar/<name>/<stamp_ns>.bin       # float32 N x 4 (x, y, z, intensity), lidar frame
  camera/<name>/<stamp_ns>.jpg|png  # RGB image
  semantics/<name>/<stamp_ns>.npy   # optional (C, H, W) class probabilities, NaN = none
  stereo/<name>/<stamp_ns>.npy      # optional float32 N x 3 points in the camera frame
  events/<name>.csv                 # optional: stamp_ns (int64 ns) of each event, e.g.
                                    #   interventions.csv (a safety driver's take-overs)
  lidar_labels/<name>/<stamp_ns>.label  # optional: uint32 per scan point (SemanticKITTI
                                    #   encoding), ontology named in log.yaml (point_labels)
  labels/<name>/<stamp_ns>.png      # optional: 8-bit class index per pixel of that camera
                                    #   frame (255 unlabelled); ontology: log.yaml's
                                    #   camera_labels, else the log's
```
The reader lists stamps from file names only; scans, images and semantics are read when
asked for, so memory stays bounded however long the drive.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_write_text
from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import CameraModel, PoseTrack, check_rigid
from fewshot_seg.formats.logs.point_labels import (
    LABEL_SUFFIX,
    LIDAR_LABELS_FOLDER,
    PointLabelSpec,
    parse_label_spec,
)

POSE_COLUMNS = ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
#: Per-frame camera labels: ``labels/<camera>/<stamp_ns>.png``.
CAMERA_LABELS_FOLDER = "labels"
CAMERA_LABELS_KEY = "camera_labels"
EVENTS_FOLDER = "events"
#: Event names are file names (``events/<name>.csv``): no separators, no dots.
_EVENT_NAME = re.compile(r"[A-Za-z0-9_-]+")
_INT64_MAX = np.iinfo(np.int64).max


@dataclass(frozen=True)
class LogCalibration:
    """``log.yaml``: the ontology name and every sensor's calibration.

    Attributes:
        ontology: ontology name or path (``offroad6``).
        cameras: camera name -> :class:`CameraModel`, in the file's order.
        lidars: lidar name -> (4, 4) float64 ``T_vehicle_lidar``.
        lidar_labels: the ontology (and remap) of ``lidar_labels/``; None without labels.
        camera_labels: the ontology (and remap to ``ontology``) of ``labels/``; None when
            the camera labels (if any) are in the log's ontology.
    """

    ontology: str
    cameras: dict[str, CameraModel] = field(default_factory=dict)
    lidars: dict[str, np.ndarray] = field(default_factory=dict)
    lidar_labels: PointLabelSpec | None = None
    camera_labels: PointLabelSpec | None = None

    def to_dict(self) -> dict:
        """The YAML form of ``log.yaml``."""
        return {
            "ontology": self.ontology,
            "cameras": {
                name: {
                    "width": int(cam.width),
                    "height": int(cam.height),
                    "K": [
                        float(cam.K[0, 0]),
                        float(cam.K[1, 1]),
                        float(cam.K[0, 2]),
                        float(cam.K[1, 2]),
                    ],
                    "dist": [float(v) for v in cam.dist],
                    "T_vehicle_camera": np.asarray(cam.T_vehicle_camera).tolist(),
                }
                for name, cam in self.cameras.items()
            },
            "lidars": {
                name: {"T_vehicle_lidar": np.asarray(T).tolist()} for name, T in self.lidars.items()
            },
            **({"lidar_labels": self.lidar_labels.to_dict()} if self.lidar_labels else {}),
            **({CAMERA_LABELS_KEY: self.camera_labels.to_dict()} if self.camera_labels else {}),
        }


def _camera_from_dict(name: str, entry: object, where: str) -> CameraModel:
    if not isinstance(entry, dict):
        raise FewshotError(where, f"camera {name}: expected a mapping")
    what = f"camera {name}"
    for key in ("width", "height"):
        value = entry.get(key)
        if not isinstance(value, int) or value <= 0:
            raise FewshotError(where, f"{what}: '{key}' must be a positive integer")
    intrinsics = entry.get("K")
    if intrinsics is None:
        raise FewshotError(where, f"{what}: no intrinsics 'K' [fx, fy, cx, cy]")
    try:
        k = np.asarray(intrinsics, dtype=np.float64)
    except (TypeError, ValueError):
        raise FewshotError(where, f"{what}: 'K' must be four numbers") from None
    if k.shape != (4,) or not np.isfinite(k).all() or k[0] <= 0 or k[1] <= 0:
        raise FewshotError(where, f"{what}: 'K' must be [fx, fy, cx, cy] with fx, fy > 0")
    try:
        dist = np.asarray(entry.get("dist", [0.0] * 5), dtype=np.float64)
    except (TypeError, ValueError):
        raise FewshotError(where, f"{what}: 'dist' must be five numbers") from None
    if dist.shape != (5,) or not np.isfinite(dist).all():
        raise FewshotError(where, f"{what}: 'dist' must be [k1, k2, p1, p2, k3]")
    if "T_vehicle_camera" not in entry:
        raise FewshotError(where, f"{what}: no 'T_vehicle_camera'")
    K = np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1]], dtype=np.float64)
    T = check_rigid(entry["T_vehicle_camera"], where, f"{what}: T_vehicle_camera")
    return CameraModel(name, entry["width"], entry["height"], K, dist, T)


def read_calibration(path: str | os.PathLike[str]) -> LogCalibration:
    """Read and validate ``log.yaml``.

    Raises:
        FewshotError: malformed YAML, a camera without K, a bad transform, no lidars.
    """
    where = str(path)
    data = read_yaml_mapping(path)
    ontology = data.get("ontology")
    if not isinstance(ontology, str) or not ontology:
        raise FewshotError(where, "'ontology' must name an ontology (e.g. offroad6)")
    cameras_raw = data.get("cameras") or {}
    lidars_raw = data.get("lidars") or {}
    if not isinstance(cameras_raw, dict) or not isinstance(lidars_raw, dict):
        raise FewshotError(where, "'cameras' and 'lidars' must be mappings of name -> entry")
    if not lidars_raw:
        raise FewshotError(where, "no lidars: a log needs at least one")
    cameras = {str(n): _camera_from_dict(str(n), e, where) for n, e in cameras_raw.items()}
    lidars = {}
    for name, entry in lidars_raw.items():
        if not isinstance(entry, dict) or "T_vehicle_lidar" not in entry:
            raise FewshotError(where, f"lidar {name}: no 'T_vehicle_lidar'")
        lidars[str(name)] = check_rigid(
            entry["T_vehicle_lidar"], where, f"lidar {name}: T_vehicle_lidar"
        )
    labels = parse_label_spec(data.get("lidar_labels"), where)
    camera_labels = parse_label_spec(data.get(CAMERA_LABELS_KEY), where, CAMERA_LABELS_KEY)
    return LogCalibration(ontology, cameras, lidars, labels, camera_labels)


def read_poses(path: str | os.PathLike[str]) -> PoseTrack:
    """Read ``poses.csv`` into a :class:`PoseTrack`.

    Raises:
        FewshotError: missing columns, non-finite values, a zero quaternion, stamps that do
            not strictly increase.
    """
    path = Path(path)
    if not path.is_file():
        raise FewshotError(path, "no such file")
    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"not a readable CSV: {exc}") from None
    missing = [c for c in POSE_COLUMNS if c not in table.columns]
    if missing:
        raise FewshotError(path, f"missing columns: {', '.join(missing)}")
    if len(table) == 0:
        raise FewshotError(path, "no poses")
    try:
        stamps = table["stamp_ns"].to_numpy(dtype=np.int64)
        values = table[list(POSE_COLUMNS[1:])].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise FewshotError(path, "non-numeric values") from None
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        raise FewshotError(path, f"non-finite pose at row {int(np.flatnonzero(bad)[0]) + 2}")
    norms = np.linalg.norm(values[:, 3:], axis=1)
    if (norms < 1e-6).any():
        raise FewshotError(path, f"zero quaternion at row {int(np.argmax(norms < 1e-6)) + 2}")
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], values[order]
    if (np.diff(stamps) <= 0).any():
        raise FewshotError(path, "duplicate stamps")
    return PoseTrack(stamps, values[:, :3], values[:, 3:] / norms[order, None])


def check_event_name(name: str, where: str | os.PathLike[str]) -> str:
    """``name`` if it can be an event file name (letters, digits, ``_``, ``-``).

    Raises:
        FewshotError: anything else (a path separator, a dot, an empty name), naming ``where``.
    """
    if not isinstance(name, str) or not _EVENT_NAME.fullmatch(name):
        raise FewshotError(where, f"event name {name!r}: use letters, digits, '_' or '-'")
    return name


def read_events(path: str | os.PathLike[str]) -> np.ndarray:
    """Read an events CSV: a ``stamp_ns`` column (more columns allowed, and ignored).

    Used for a log's ``events/<name>.csv`` and for a user's own file (``--interventions``).

    Returns:
        (N,) int64 stamps (ns), sorted, duplicates removed; empty for a header-only file.

    Raises:
        FewshotError: no such file, not a CSV, no ``stamp_ns`` column, an empty, non-integer,
            negative or out-of-range stamp (the message names the row).
    """
    path = Path(path)
    if not path.is_file():
        raise FewshotError(path, "no such file")
    try:
        # Read as text: a float parse would round 19-digit nanosecond stamps silently.
        table = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise FewshotError(path, "empty file: expected a 'stamp_ns' column") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"not a readable CSV: {exc}") from None
    table.columns = [str(c).strip() for c in table.columns]
    if "stamp_ns" not in table.columns:
        raise FewshotError(path, "no 'stamp_ns' column")
    text = table["stamp_ns"].str.strip()
    digits = text.str.fullmatch(r"[0-9]+")
    if not digits.all():
        row = int(np.flatnonzero(~digits.to_numpy())[0])
        value = text.iloc[row]
        what = "negative" if value.startswith("-") and value[1:].isdigit() else "not an integer"
        raise FewshotError(path, f"row {row + 2}: stamp_ns {value!r} is {what} (int64 ns)")
    # Python ints: exact for any length, so an out-of-range stamp is caught, not wrapped.
    values = [int(v) for v in text]
    if values and max(values) > _INT64_MAX:
        row = int(np.argmax(np.array([v > _INT64_MAX for v in values])))
        raise FewshotError(path, f"row {row + 2}: stamp_ns {text.iloc[row]} exceeds int64")
    return np.unique(np.array(values, dtype=np.int64))


def write_events(path: str | os.PathLike[str], stamps: np.ndarray) -> None:
    """Write an events CSV (``stamp_ns`` column, sorted, unique) atomically.

    Args:
        path: the file (``events/<name>.csv`` of a log).
        stamps: (N,) integer stamps (ns), >= 0.

    Raises:
        ValueError: a negative or non-integer stamp (a writer's bug, not user input).
    """
    stamps = np.asarray(stamps)
    if stamps.size and (stamps.dtype.kind not in "iu" or stamps.min() < 0):
        raise ValueError("event stamps must be non-negative integers (ns)")
    values = np.unique(stamps.astype(np.int64))
    text = "stamp_ns\n" + "".join(f"{int(v)}\n" for v in values)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)


def _stamps(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    """Files ``<stamp_ns><suffix>`` in a folder, by stamp (other files are ignored)."""
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for entry in os.scandir(folder):
        stem, suffix = os.path.splitext(entry.name)
        if suffix.lower() in suffixes and stem.isdigit():
            out[int(stem)] = Path(entry.path)
    return out


@dataclass(frozen=True)
class ScanRef:
    """One LiDAR scan of the log: which lidar, when (ns), where its file is."""

    lidar: str
    stamp: int
    path: Path


class SensorStream:
    """The files of one sensor folder, by stamp, with nearest-stamp look-up."""

    def __init__(self, files: dict[int, Path]) -> None:
        self.stamps = np.array(sorted(files), dtype=np.int64)
        self.files = files

    def __len__(self) -> int:
        return len(self.stamps)

    def nearest(self, stamp: int, max_dt_ns: int) -> int | None:
        """Stamp of the file nearest ``stamp`` within ``max_dt_ns``, or None."""
        if len(self.stamps) == 0:
            return None
        i = int(np.searchsorted(self.stamps, stamp))
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self.stamps):
                dt = abs(int(self.stamps[j]) - int(stamp))
                if dt <= max_dt_ns and (best is None or dt < abs(best - stamp)):
                    best = int(self.stamps[j])
        return best


class LogFolder:
    """A log folder opened for reading (stamps listed, nothing else loaded)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FewshotError(self.root, "no such log folder")
        self.calibration = read_calibration(self.root / "log.yaml")
        self.poses = read_poses(self.root / "poses.csv")
        lidar_root = self.root / "lidar"
        if not lidar_root.is_dir():
            raise FewshotError(lidar_root, "no such folder (a log needs lidar/<name>/)")
        self.scans: dict[str, SensorStream] = {}
        for name in self.calibration.lidars:
            folder = lidar_root / name
            if not folder.is_dir():
                raise FewshotError(folder, f"no such folder (lidar {name} is in log.yaml)")
            self.scans[name] = SensorStream(_stamps(folder, (".bin",)))
        self.cameras: dict[str, SensorStream] = {}
        self.semantics: dict[str, SensorStream] = {}
        self.stereo: dict[str, SensorStream] = {}
        for name in self.calibration.cameras:
            self.cameras[name] = SensorStream(_stamps(self.root / "camera" / name, IMAGE_SUFFIXES))
            sem = self.root / "semantics" / name
            if sem.is_dir():
                self.semantics[name] = SensorStream(_stamps(sem, (".npy",)))
            stereo = self.root / "stereo" / name
            if stereo.is_dir():
                self.stereo[name] = SensorStream(_stamps(stereo, (".npy",)))
        self.lidar_labels: dict[str, SensorStream] = {}
        labels_root = self.root / LIDAR_LABELS_FOLDER
        if labels_root.is_dir():
            if self.calibration.lidar_labels is None:
                raise FewshotError(
                    self.root / "log.yaml",
                    f"{LIDAR_LABELS_FOLDER}/ is present but no 'lidar_labels: {{ontology: ...}}' "
                    "names the ontology of its ids",
                )
            for entry in sorted(labels_root.iterdir()):
                if entry.name not in self.calibration.lidars:
                    raise FewshotError(entry, f"no lidar {entry.name!r} in log.yaml")
                self.lidar_labels[entry.name] = SensorStream(_stamps(entry, (LABEL_SUFFIX,)))
        # Per-frame camera labels (ground truth, or a person's): labels/<camera>/<stamp>.png.
        self.camera_labels: dict[str, SensorStream] = {}
        camera_labels_root = self.root / CAMERA_LABELS_FOLDER
        if camera_labels_root.is_dir():
            for entry in sorted(camera_labels_root.iterdir()):
                if entry.name not in self.calibration.cameras:
                    raise FewshotError(entry, f"no camera {entry.name!r} in log.yaml")
                self.camera_labels[entry.name] = SensorStream(_stamps(entry, (".png",)))

    @property
    def camera_labels_ontology(self) -> str:
        """The ontology of ``labels/``: ``camera_labels.ontology`` of log.yaml, else the
        log's own.
        """
        spec = self.calibration.camera_labels
        return spec.ontology if spec is not None else self.calibration.ontology

    def camera_label_path(self, camera: str, stamp: int) -> Path:
        """``labels/<camera>/<stamp>.png``.

        Raises:
            FewshotError: the frame has no label (naming the file that is missing).
        """
        stream = self.camera_labels.get(camera)
        if stream is None or int(stamp) not in stream.files:
            raise FewshotError(
                self.root / CAMERA_LABELS_FOLDER / camera / f"{int(stamp)}.png",
                "no such label (the frame has no camera label; `fewshot synth log --labels` "
                "writes them)",
            )
        return stream.files[int(stamp)]

    @property
    def has_semantics(self) -> bool:
        return bool(self.semantics)

    def iter_scans(self) -> Iterator[ScanRef]:
        """Every scan of every lidar in time order (ties: the order of log.yaml)."""
        refs = [
            (int(stamp), i, name)
            for i, (name, stream) in enumerate(self.scans.items())
            for stamp in stream.stamps
        ]
        refs.sort()
        for stamp, _, name in refs:
            yield ScanRef(name, stamp, self.scans[name].files[stamp])

    def num_scans(self) -> int:
        return sum(len(s) for s in self.scans.values())

    def duration_s(self) -> float:
        """Time span of the scans (s)."""
        stamps = [s.stamps for s in self.scans.values() if len(s)]
        if not stamps:
            return 0.0
        all_stamps = np.concatenate(stamps)
        return float(all_stamps.max() - all_stamps.min()) * 1e-9

    def event_names(self) -> list[str]:
        """Names of the ``events/<name>.csv`` files of the log, sorted."""
        folder = self.root / EVENTS_FOLDER
        if not folder.is_dir():
            return []
        return sorted(p.stem for p in folder.glob("*.csv") if _EVENT_NAME.fullmatch(p.stem))

    def events(self, name: str) -> np.ndarray:
        """Stamps of the log's ``events/<name>.csv`` (e.g. ``interventions``).

        Returns:
            (N,) int64 stamps (ns), sorted and unique; empty when the log has no such file.

        Raises:
            FewshotError: a malformed events file (see :func:`read_events`), a bad name.
        """
        path = self.root / EVENTS_FOLDER / f"{check_event_name(name, self.root)}.csv"
        if not path.exists():
            return np.empty(0, dtype=np.int64)
        return read_events(path)

    def semantics_path(self, camera: str, stamp: int) -> Path:
        return self.semantics[camera].files[stamp]

    def image_path(self, camera: str, stamp: int) -> Path:
        return self.cameras[camera].files[stamp]


def read_scan(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI-layout scan: (N, 4) float32 x, y, z (m, lidar frame), intensity.

    Raises:
        FewshotError: missing file, or a size that is not a whole number of 16-byte points
            (a truncated scan).
    """
    try:
        data = np.fromfile(path, dtype=np.float32)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except OSError as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    if data.size % 4:
        raise FewshotError(
            path, f"truncated scan: {data.size * 4} bytes is not a multiple of 16 (x,y,z,i)"
        )
    return data.reshape(-1, 4)


def read_npy(path: str | os.PathLike[str]) -> np.ndarray:
    """``np.load`` without pickles; any failure is a :class:`FewshotError`."""
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        raise FewshotError(path, f"not a readable .npy file: {exc}") from None


def read_semantics(path: str | os.PathLike[str], num_classes: int) -> np.ndarray:
    """Read ``semantics/<camera>/<stamp>.npy``: (C, H, W) float16/32 probabilities."""
    sem = read_npy(path)
    if sem.ndim != 3 or sem.shape[0] != num_classes or sem.dtype.kind != "f":
        raise FewshotError(
            path,
            f"expected float (C={num_classes}, H, W) class probabilities, got {sem.dtype} "
            f"{sem.shape}",
        )
    return sem


def read_stereo(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``stereo/<camera>/<stamp>.npy``: (N, 3) float32 points in the camera frame."""
    pts = read_npy(path)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype.kind != "f":
        raise FewshotError(path, f"expected float N x 3 points, got {pts.dtype} {pts.shape}")
    return pts.astype(np.float32, copy=False)


class LogWriter:
    """Write a log folder atomically (the temporary folder is renamed on success).

    Use as a context manager; files go into ``writer.root``; ``poses`` and the calibration
    are written on exit.
    """

    def __init__(self, dst: str | os.PathLike[str], overwrite: bool = False) -> None:
        self.dst = Path(dst)
        self.overwrite = overwrite
        self.calibration: LogCalibration | None = None
        self._poses: list[tuple[int, np.ndarray]] = []
        self._directory = atomic_directory(self.dst, overwrite=overwrite)
        self.root = Path()

    def __enter__(self) -> LogWriter:
        self.root = self._directory.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                self._finish()
            except BaseException as err:
                # Let the temporary folder be removed, then report the failure.
                self._directory.__exit__(type(err), err, err.__traceback__)
                raise
        return bool(self._directory.__exit__(exc_type, exc, tb))

    def _finish(self) -> None:
        if self.calibration is None:
            raise FewshotError(self.dst, "no calibration was set for the log")
        if not self._poses:
            raise FewshotError(self.dst, "no vehicle poses were found for the log")
        atomic_write_text(
            self.root / "log.yaml", yaml.safe_dump(self.calibration.to_dict(), sort_keys=False)
        )
        poses = sorted(self._poses, key=lambda p: p[0])
        table = pd.DataFrame(np.array([p[1] for p in poses]), columns=list(POSE_COLUMNS[1:]))
        table.insert(0, "stamp_ns", np.array([p[0] for p in poses], dtype=np.int64))
        table = table.drop_duplicates("stamp_ns", keep="last")
        table.to_csv(self.root / "poses.csv", index=False, float_format="%.17g")

    def add_pose(self, stamp: int, xyz: np.ndarray, quaternion_xyzw: np.ndarray) -> None:
        """Record the vehicle pose at ``stamp`` ns: position (m) and (qx, qy, qz, qw)."""
        pose = np.r_[np.asarray(xyz, float), np.asarray(quaternion_xyzw, float)]
        self._poses.append((int(stamp), pose))

    def _file(self, kind: str, sensor: str, stamp: int, suffix: str) -> Path:
        folder = self.root / kind / sensor
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{int(stamp)}{suffix}"

    def write_scan(self, lidar: str, stamp: int, points: np.ndarray) -> None:
        """Write an (N, 4) float32 scan (x, y, z, intensity in the lidar frame)."""
        np.ascontiguousarray(points, dtype=np.float32).tofile(
            self._file("lidar", lidar, stamp, ".bin")
        )

    def write_image(self, camera: str, stamp: int, rgb: np.ndarray, suffix: str = ".png") -> None:
        """Write an (H, W, 3) uint8 RGB image."""
        from fewshot_seg.formats.images import write_rgb

        write_rgb(self._file("camera", camera, stamp, suffix), rgb)

    def write_image_bytes(self, camera: str, stamp: int, data: bytes, suffix: str) -> None:
        """Write an already encoded image (a JPEG from a CompressedImage) unchanged."""
        self._file("camera", camera, stamp, suffix).write_bytes(data)

    def write_semantics(self, camera: str, stamp: int, probs: np.ndarray) -> None:
        """Write (C, H, W) float16/32 class probabilities."""
        np.save(self._file("semantics", camera, stamp, ".npy"), probs)

    def write_stereo(self, camera: str, stamp: int, points: np.ndarray) -> None:
        """Write (N, 3) float32 stereo points in the camera frame."""
        np.save(self._file("stereo", camera, stamp, ".npy"), np.asarray(points, np.float32))

    def write_point_labels(self, lidar: str, stamp: int, data: bytes) -> None:
        """Write a scan's ``.label`` file (uint32 per point, SemanticKITTI encoding) unchanged."""
        self._file(LIDAR_LABELS_FOLDER, lidar, stamp, LABEL_SUFFIX).write_bytes(data)

    def write_camera_label(self, camera: str, stamp: int, label: np.ndarray) -> None:
        """Write ``labels/<camera>/<stamp>.png``: (H, W) uint8 class indices, 255 unlabelled,
        in the ontology of ``calibration.camera_labels`` (else the log's).
        """
        from fewshot_seg.formats.images import write_label

        write_label(self._file(CAMERA_LABELS_FOLDER, camera, stamp, ".png"), label)

    def write_events(self, name: str, stamps: np.ndarray) -> None:
        """Write ``events/<name>.csv``: (N,) int64 stamps (ns) of the events, any order."""
        write_events(self.root / EVENTS_FOLDER / f"{check_event_name(name, self.dst)}.csv", stamps)
