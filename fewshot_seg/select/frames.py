"""What ``fewshot select`` reads: the frames of one camera of a log, or a folder of images.

A log folder (``docs/formats.md``, "The robot log") gives stamps, the pose track (for
reverses) and the ``events/interventions.csv`` it may hold; a folder of images gives only
the images, with stamps when every file is named by an integer nanosecond stamp (as log
cameras are).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import PoseTrack

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Ontology


@dataclass(frozen=True)
class FrameSource:
    """The frames to rank.

    Attributes:
        root: the log folder or image folder.
        kind: ``log`` or ``images``.
        paths: (F) image files, in time order for a log.
        names: (F) output file names (with suffix), unique.
        stamps: (F,) int64 ns, or None when the frames have no time.
        camera: the log camera (None for an image folder).
        poses: the vehicle's pose track (None for an image folder).
        interventions: (I,) int64 ns stamps of the log's ``events/interventions.csv`` (empty
            when it has none); None for an image folder.
    """

    root: Path
    kind: str
    paths: list[Path]
    names: list[str]
    stamps: np.ndarray | None
    camera: str | None = None
    poses: PoseTrack | None = None
    interventions: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.paths)


def is_log_folder(path: Path) -> bool:
    """Whether ``path`` looks like a log folder (it has ``log.yaml``)."""
    return (path / "log.yaml").is_file()


def read_source(source: str | os.PathLike[str], camera: str | None = None) -> FrameSource:
    """Open a log folder (one camera's frames) or a folder of images.

    Args:
        source: the folder.
        camera: the log camera to rank (default: the first in ``log.yaml``); not allowed for an
            image folder.

    Raises:
        FewshotError: no such folder, an unknown camera, a camera without frames, a folder
            without images.
    """
    root = Path(source)
    if not root.is_dir():
        raise FewshotError(root, "no such folder (expected a log folder or a folder of images)")
    if is_log_folder(root):
        return _read_log(root, camera)
    if camera is not None:
        raise FewshotError(root, "--camera needs a log folder (this one has no log.yaml)")
    from fewshot_seg.evaluate.predict import collect_images

    found = collect_images([root])
    paths = [path for path, _ in found]
    names = [name.replace("/", "__") + path.suffix.lower() for path, name in found]
    stems = [path.stem for path in paths]
    stamps = None
    if all(stem.isdigit() for stem in stems):
        stamps = np.array([int(stem) for stem in stems], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        paths, names = [paths[i] for i in order], [names[i] for i in order]
        stamps = stamps[order]
    return FrameSource(root, "images", paths, names, stamps)


def _read_log(root: Path, camera: str | None) -> FrameSource:
    from fewshot_seg.formats.logs.folder import LogFolder

    log = LogFolder(root)
    cameras = list(log.cameras)
    if not cameras:
        raise FewshotError(root / "log.yaml", "the log has no cameras to select frames from")
    name = camera or cameras[0]
    if name not in log.cameras:
        raise FewshotError(root, f"no camera {name!r} (the log has: {', '.join(cameras)})")
    stream = log.cameras[name]
    stamps = np.asarray(sorted(int(s) for s in stream.stamps), dtype=np.int64)
    if len(stamps) == 0:
        raise FewshotError(root / "camera" / name, "no images for this camera")
    paths = [stream.files[int(s)] for s in stamps]
    names = [f"{name}_{int(s)}{p.suffix.lower()}" for s, p in zip(stamps, paths, strict=True)]
    return FrameSource(
        root, "log", paths, names, stamps, name, log.poses, log.events("interventions")
    )


def camera_truth(
    source: FrameSource, ontology: Ontology
) -> Callable[[int], np.ndarray | None] | None:
    """The true classes of a frame, where the log has camera labels in the model's ontology.

    A log's ``labels/<camera>/<stamp>.png`` (``fewshot synth log --labels``, or a person's),
    remapped by log.yaml's ``camera_labels`` remap. None when the source is no log, its
    camera has no labels, or they end in another ontology than the model's (nothing to
    compare the pre-annotations with).

    Returns:
        ``truth(frame index)`` -> (H, W) uint8 classes, or None for a frame without a label.
    """
    from fewshot_seg.core.ontology import load_remap
    from fewshot_seg.formats.images import read_label
    from fewshot_seg.formats.logs.folder import LogFolder

    if source.kind != "log" or source.stamps is None:
        return None
    log = LogFolder(source.root)
    stream = log.camera_labels.get(str(source.camera))
    spec = log.calibration.camera_labels
    remap = load_remap(spec.remap) if spec is not None and spec.remap else None
    target = remap.target.name if remap is not None else log.camera_labels_ontology
    if stream is None or target != getattr(ontology, "name", None):
        return None
    stamps = source.stamps

    def truth(index: int) -> np.ndarray | None:
        path = stream.files.get(int(stamps[index]))
        if path is None:
            return None
        raw = read_label(path)
        return remap.apply(raw, path) if remap is not None else raw

    return truth
