"""Writing a log folder: :class:`LogWriter`, the one writer of every log.

Converters, the simulator and the test worlds all write through it.

The folder is written into a temporary sibling and renamed into place on success
(:func:`fewshot_seg.core.atomic.atomic_directory`), so a reader never sees half a log and
a killed run leaves nothing behind. ``log.yaml`` (through its schema,
:mod:`fewshot_seg.formats.logs.log_yaml`) and ``poses.csv`` are written on exit; sensor
files as they come. The layout is docs/formats.md ("The robot log").
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath
from types import TracebackType

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_write_text
from fewshot_seg.core.configs import (
    names_a_file,
    read_yaml_mapping,
    resolve_beside,
    resolve_config,
)
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.events import EVENTS_FOLDER, check_event_name, write_events
from fewshot_seg.formats.logs.layout import (
    CAMERA_FOLDER,
    CAMERA_LABELS_FOLDER,
    CONFIGS_FOLDER,
    FORMAT_ENTRIES,
    LIDAR_FOLDER,
    LOG_YAML,
    POSE_COLUMNS,
    POSES_CSV,
    SEMANTICS_FOLDER,
    STEREO_FOLDER,
)
from fewshot_seg.formats.logs.log_yaml import LogCalibration
from fewshot_seg.formats.logs.point_labels import (
    LABEL_SUFFIX,
    LIDAR_LABELS_FOLDER,
    PointLabelSpec,
)

__all__ = ["LogWriter"]


class LogWriter:
    """Write a log folder atomically (the temporary folder is renamed on success).

    Use as a context manager; set ``calibration`` and add poses before the block ends:
    ``log.yaml`` and ``poses.csv`` are written on exit, and a log without either is an error
    (nothing is left behind).

    Args:
        dst: the log folder to create.
        overwrite: replace an existing ``dst`` (else an existing ``dst`` is an error).
        pose_digits: significant digits of the numbers of ``poses.csv``; 17 (the default)
            reads back exactly, fewer make a smaller file of rounded poses.
    """

    def __init__(
        self, dst: str | os.PathLike[str], *, overwrite: bool = False, pose_digits: int = 17
    ) -> None:
        if not 1 <= pose_digits <= 17:
            raise ValueError("pose_digits must be between 1 and 17")
        self.dst = Path(dst)
        self.overwrite = overwrite
        self.pose_digits = pose_digits
        self.calibration: LogCalibration | None = None
        self._stamps: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._directory = atomic_directory(self.dst, overwrite=overwrite)
        self.root = Path()
        self._copies: dict[str, Path] = {}  # configs/<kind>/<file> -> the file copied there

    def __enter__(self) -> LogWriter:
        self.root = self._directory.__enter__()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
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
            self.root / LOG_YAML,
            yaml.safe_dump(self.calibration.to_dict(self.dst / LOG_YAML), sort_keys=False),
        )
        stamps = np.concatenate(self._stamps)
        values = np.concatenate(self._poses)
        order = np.argsort(stamps, kind="stable")
        table = pd.DataFrame(values[order], columns=list(POSE_COLUMNS[1:]))
        table.insert(0, "stamp_ns", stamps[order])
        table = table.drop_duplicates("stamp_ns", keep="last")
        table.to_csv(self.root / POSES_CSV, index=False, float_format=f"%.{self.pose_digits}g")

    def add_pose(self, stamp: int, xyz: np.ndarray, quaternion_xyzw: np.ndarray) -> None:
        """Record the vehicle pose at ``stamp`` ns: position (m) and (qx, qy, qz, qw).

        A stamp given twice keeps the pose added last.
        """
        pose = np.r_[np.asarray(xyz, float), np.asarray(quaternion_xyzw, float)]
        self.add_poses(np.array([stamp], dtype=np.int64), pose[None, :3], pose[None, 3:])

    def add_poses(self, stamps: np.ndarray, xyz: np.ndarray, quaternions_xyzw: np.ndarray) -> None:
        """Record many vehicle poses at once.

        Args:
            stamps: (N,) integer stamps (ns).
            xyz: (N, 3) positions in the world frame (m).
            quaternions_xyzw: (N, 4) orientations (qx, qy, qz, qw), vehicle -> world.
        """
        stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
        values = np.c_[np.asarray(xyz, np.float64), np.asarray(quaternions_xyzw, np.float64)]
        if values.shape != (len(stamps), 7):
            raise ValueError(f"expected N x 3 positions and N x 4 quaternions, N={len(stamps)}")
        self._stamps.append(stamps)
        self._poses.append(values)

    def _file(self, kind: str, sensor: str, stamp: int, suffix: str) -> Path:
        folder = self.root / kind / sensor
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{int(stamp)}{suffix}"

    def write_scan(self, lidar: str, stamp: int, points: np.ndarray) -> None:
        """Write an (N, 4) float32 scan (x, y, z in m, intensity; the lidar frame)."""
        np.ascontiguousarray(points, dtype=np.float32).tofile(
            self._file(LIDAR_FOLDER, lidar, stamp, ".bin")
        )

    def write_image(
        self, camera: str, stamp: int, rgb: np.ndarray, *, suffix: str = ".png"
    ) -> None:
        """Write an (H, W, 3) uint8 RGB image (``suffix`` .png or .jpg)."""
        from fewshot_seg.formats.images import write_rgb

        write_rgb(self._file(CAMERA_FOLDER, camera, stamp, suffix), rgb)

    def write_image_bytes(self, camera: str, stamp: int, data: bytes, *, suffix: str) -> None:
        """Write an already encoded image (a JPEG from a CompressedImage) unchanged."""
        self._file(CAMERA_FOLDER, camera, stamp, suffix).write_bytes(data)

    def write_semantics(self, camera: str, stamp: int, probs: np.ndarray) -> None:
        """Write (C, H, W) float16/32 class probabilities of a camera frame (NaN: none)."""
        np.save(self._file(SEMANTICS_FOLDER, camera, stamp, ".npy"), probs)

    def write_stereo(self, camera: str, stamp: int, points: np.ndarray) -> None:
        """Write (N, 3) float32 stereo points in the camera frame (m)."""
        np.save(self._file(STEREO_FOLDER, camera, stamp, ".npy"), np.asarray(points, np.float32))

    def write_point_labels(self, lidar: str, stamp: int, data: bytes) -> None:
        """Write a scan's ``.label`` file (uint32 per point, SemanticKITTI encoding) unchanged."""
        self._file(LIDAR_LABELS_FOLDER, lidar, stamp, LABEL_SUFFIX).write_bytes(data)

    def write_camera_label(self, camera: str, stamp: int, label: np.ndarray) -> None:
        """Write ``labels/<camera>/<stamp>.png``: (H, W) uint8 class indices, 255 unlabelled.

        The ontology is ``calibration.camera_labels`` (else the log's).
        """
        from fewshot_seg.formats.images import write_label

        write_label(self._file(CAMERA_LABELS_FOLDER, camera, stamp, ".png"), label)

    def write_events(self, name: str, stamps: np.ndarray) -> None:
        """Write ``events/<name>.csv``: (N,) int64 stamps (ns) of the events, any order."""
        write_events(self.root / EVENTS_FOLDER / f"{check_event_name(name, self.dst)}.csv", stamps)

    def config_reference(
        self,
        kind: str,
        name_or_path: str | os.PathLike[str],
        anchor: str | os.PathLike[str] = "",
    ) -> str:
        """What ``log.yaml`` records for an ontology or remap, so that it resolves anywhere.

        A name of ``configs/<kind>/`` (``offroad6``, ``semantic_kitti``) is recorded as it
        is: it resolves wherever the project is installed. A file given by path (looked up
        beside ``anchor``, the config naming it, first) is copied into the log as
        ``configs/<kind>/<file name>`` and recorded by that path, relative to the log folder
        (the reader looks it up there). A remap's ``source`` and ``target`` given by path are
        copied too, and the remap's copy names them ``../ontologies/<file name>`` (a remap's
        paths are looked up beside it).

        Args:
            kind: ``ontologies`` or ``remaps``.
            name_or_path: the reference as the converter's config gives it.
            anchor: the file that gives it (for paths relative to that file).

        Raises:
            FewshotError: no such config; two different files of one name.
        """
        text = resolve_beside(name_or_path, anchor)
        if not names_a_file(text):
            return text
        src = resolve_config(kind, text)
        relative = f"{CONFIGS_FOLDER}/{kind}/{src.name}"
        data = src.read_bytes()
        if kind == "remaps":
            mapping = read_yaml_mapping(src)
            moved = {}
            for key in ("source", "target"):
                ref = mapping.get(key)
                if isinstance(ref, str) and names_a_file(resolve_beside(ref, src)):
                    copied = self.config_reference("ontologies", ref, src)
                    moved[key] = f"../ontologies/{PurePosixPath(copied).name}"
            if moved:
                header = f"# {src.name}, copied into the log with its ontologies beside it\n"
                dumped = yaml.safe_dump({**mapping, **moved}, sort_keys=False)
                data = (header + dumped).encode()
        earlier = self._copies.get(relative)
        target = self.root.joinpath(*PurePosixPath(relative).parts)
        if earlier is not None and target.read_bytes() != data:
            raise FewshotError(
                src, f"another file named {src.name} ({earlier}) is already copied into the log"
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        self._copies[relative] = src
        return relative

    def label_spec_reference(
        self, spec: PointLabelSpec, anchor: str | os.PathLike[str] = ""
    ) -> PointLabelSpec:
        """``lidar_labels`` / ``camera_labels`` as ``log.yaml`` records them.

        Each of the entry's ontology and remap goes through :meth:`config_reference`.
        """
        remap = None if spec.remap is None else self.config_reference("remaps", spec.remap, anchor)
        return PointLabelSpec(
            ontology=self.config_reference("ontologies", spec.ontology, anchor), remap=remap
        )

    def sidecar(self, relative: str) -> Path:
        """Where to write a file the log format does not define; its folder is created.

        A simulator's ground truth (``gt/``, ``gt_voxels.parquet``), ``scenario.yaml``.

        Readers ignore such files; they are renamed into place with the log.

        Args:
            relative: a relative POSIX path (``gt/front/<ns>.png``) whose first part is none
                of the format's entries (``log.yaml``, ``lidar/``, ``labels/``, ...).

        Raises:
            ValueError: an absolute path, ``..``, or a name of the format (a writer's bug).
        """
        parts = PurePosixPath(relative).parts
        if not parts or PurePosixPath(relative).is_absolute() or ".." in parts:
            raise ValueError(f"a sidecar is a relative path inside the log, not {relative!r}")
        if parts[0] in FORMAT_ENTRIES:
            raise ValueError(f"{parts[0]} is part of the log format: use its write_ method")
        path = self.root.joinpath(*parts)
        path.parent.mkdir(parents=True, exist_ok=True)
        return path
