"""Reading a log folder: :class:`LogFolder` lists its stamps; each ``read_*`` reads one file.

```
LOG/
  log.yaml                          # ontology + calibration (formats.logs.log_yaml)
  poses.csv                         # stamp_ns,x,y,z,qx,qy,qz,qw (vehicle pose in the world)
  lidar/<name>/<stamp_ns>.bin       # float32 N x 4 (x, y, z, intensity), lidar frame
  camera/<name>/<stamp_ns>.jpg|png  # RGB image
  semantics/<name>/<stamp_ns>.npy   # optional (C, H, W) class probabilities, NaN = none
  stereo/<name>/<stamp_ns>.npy      # optional float32 N x 3 points in the camera frame
  events/<name>.csv                 # optional: stamp_ns (int64 ns) of each event, e.g.
                                    #   interventions.csv (formats.logs.events)
  lidar_labels/<name>/<stamp_ns>.label  # optional: uint32 per scan point (SemanticKITTI
                                    #   encoding), ontology named in log.yaml (point_labels)
  labels/<name>/<stamp_ns>.png      # optional: 8-bit class index per pixel of that camera
                                    #   frame (255 unlabelled); ontology: log.yaml's
                                    #   camera_labels, else the log's
```
The reader lists stamps from file names only; scans, images and semantics are read when
asked for, so memory stays bounded however long the drive. Files at the top level that the
format does not name (a simulator's ``scenario.yaml``, ``gt/``) are ignored. The writer is
:class:`fewshot_seg.formats.logs.writer.LogWriter`; the contract is docs/formats.md ("The
robot log").
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import PoseTrack
from fewshot_seg.formats.logs.events import (
    EVENT_NAME,
    EVENTS_FOLDER,
    check_event_name,
    read_events,
)
from fewshot_seg.formats.logs.files import scan_points
from fewshot_seg.formats.logs.layout import (
    CAMERA_FOLDER,
    CAMERA_LABELS_FOLDER,
    IMAGE_SUFFIXES,
    LIDAR_FOLDER,
    LOG_YAML,
    POSE_COLUMNS,
    POSES_CSV,
    SEMANTICS_FOLDER,
    STEREO_FOLDER,
)
from fewshot_seg.formats.logs.log_yaml import read_calibration
from fewshot_seg.formats.logs.point_labels import LABEL_SUFFIX, LIDAR_LABELS_FOLDER
from fewshot_seg.formats.npy import read_npy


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
        """Open ``root``: read ``log.yaml`` and ``poses.csv``, list every sensor's stamps.

        Raises:
            FewshotError: no such folder; a bad ``log.yaml`` or ``poses.csv``; a lidar of
                ``log.yaml`` without its folder; a label folder of a sensor ``log.yaml``
                does not list; ``lidar_labels/`` without a named ontology.
        """
        self.root = Path(root)
        if not self.root.is_dir():
            raise FewshotError(self.root, "no such log folder")
        self.calibration = read_calibration(self.root / LOG_YAML)
        self.poses = read_poses(self.root / POSES_CSV)
        self.scans: dict[str, SensorStream] = self._open_lidars()
        self.cameras: dict[str, SensorStream] = {}
        self.semantics: dict[str, SensorStream] = {}
        self.stereo: dict[str, SensorStream] = {}
        for name in self.calibration.cameras:
            self.cameras[name] = SensorStream(
                _stamps(self.root / CAMERA_FOLDER / name, IMAGE_SUFFIXES)
            )
            for kind, streams in ((SEMANTICS_FOLDER, self.semantics), (STEREO_FOLDER, self.stereo)):
                folder = self.root / kind / name
                if folder.is_dir():
                    streams[name] = SensorStream(_stamps(folder, (".npy",)))
        if (self.root / LIDAR_LABELS_FOLDER).is_dir() and self.calibration.lidar_labels is None:
            raise FewshotError(
                self.root / LOG_YAML,
                f"{LIDAR_LABELS_FOLDER}/ is present but no 'lidar_labels: {{ontology: ...}}' "
                "names the ontology of its ids",
            )
        self.lidar_labels = self._open_labels(
            LIDAR_LABELS_FOLDER, LABEL_SUFFIX, self.calibration.lidars, "lidar"
        )
        # Per-frame camera labels (ground truth, or a person's): labels/<camera>/<stamp>.png.
        self.camera_labels = self._open_labels(
            CAMERA_LABELS_FOLDER, ".png", self.calibration.cameras, "camera"
        )

    def _open_lidars(self) -> dict[str, SensorStream]:
        """The scans of every lidar of ``log.yaml`` (each must have its folder)."""
        lidar_root = self.root / LIDAR_FOLDER
        if not lidar_root.is_dir():
            raise FewshotError(lidar_root, "no such folder (a log needs lidar/<name>/)")
        scans = {}
        for name in self.calibration.lidars:
            folder = lidar_root / name
            if not folder.is_dir():
                raise FewshotError(folder, f"no such folder (lidar {name} is in log.yaml)")
            scans[name] = SensorStream(_stamps(folder, (".bin",)))
        return scans

    def _open_labels(
        self, kind: str, suffix: str, sensors: Mapping[str, object], what: str
    ) -> dict[str, SensorStream]:
        """The label files of ``kind/<sensor>/``; a folder of an unknown sensor is an error."""
        streams: dict[str, SensorStream] = {}
        root = self.root / kind
        if root.is_dir():
            for entry in sorted(root.iterdir()):
                if entry.name not in sensors:
                    raise FewshotError(entry, f"no {what} {entry.name!r} in log.yaml")
                streams[entry.name] = SensorStream(_stamps(entry, (suffix,)))
        return streams

    @property
    def camera_labels_ontology(self) -> str:
        """The ontology of ``labels/``: log.yaml's ``camera_labels.ontology``, else the log's."""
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
        """Whether any camera has ``semantics/``."""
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
        """Scans of every lidar together."""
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
        return sorted(p.stem for p in folder.glob("*.csv") if EVENT_NAME.fullmatch(p.stem))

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
        """``semantics/<camera>/<stamp>.npy`` (KeyError when the frame has none)."""
        return self.semantics[camera].files[stamp]

    def image_path(self, camera: str, stamp: int) -> Path:
        """``camera/<camera>/<stamp>.<suffix>`` (KeyError when there is no such image)."""
        return self.cameras[camera].files[stamp]


def read_scan(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI-layout scan: (N, 4) float32 x, y, z (m, lidar frame), intensity.

    The size is checked first (:func:`~fewshot_seg.formats.logs.files.scan_points`):
    ``np.fromfile`` alone drops a partial trailing float, and a file cut by 14 bytes would
    read as one point fewer.

    Raises:
        FewshotError: missing file, or a size that is not a whole number of 16-byte points
            (a truncated scan; the message gives its size in bytes).
    """
    points = scan_points(path)
    try:
        data = np.fromfile(path, dtype="<f4")
    except OSError as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    if data.size != 4 * points:  # changed while being read
        raise FewshotError(path, f"read {data.size * 4} bytes, but the file has {points * 16}")
    return data.reshape(-1, 4)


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
