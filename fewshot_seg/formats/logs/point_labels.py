"""Per-point LiDAR labels in the SemanticKITTI encoding (RELLIS-3D, SemanticKITTI, ...).

A ``.label`` file holds one little-endian uint32 per point of the scan with the same stamp
(or frame number), in the scan's point order: the low 16 bits are the semantic class id of
the labels' ontology, the high 16 bits an instance id (unused here). A log keeps them as
``lidar_labels/<lidar>/<stamp_ns>.label``; ``log.yaml`` names their ontology and the remap
to the map's ontology::

    lidar_labels: {ontology: rellis, remap: rellis}

``remap`` may be left out when the labels already are in the log's ontology.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Name, Schema, validate

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Ontology, Remap

LABEL_SUFFIX = ".label"
LIDAR_LABELS_FOLDER = "lidar_labels"


class PointLabelSpec(Schema):
    """``lidar_labels`` (or ``camera_labels``) of log.yaml: the ids' ontology and remap.

    Attributes:
        ontology: name or path of the ontology of the raw ids (``rellis``).
        remap: name or path of the remap from it to the log's ontology; None when the labels
            are in the log's ontology already.
    """

    ontology: Name
    remap: Name | None = None

    def to_dict(self) -> dict[str, str]:
        """The YAML form: ``{ontology: ..., remap: ...}`` (no ``remap`` when None)."""
        return self.model_dump(exclude_none=True)


def parse_label_spec(
    entry: object, where: str | os.PathLike[str], key: str = "lidar_labels"
) -> PointLabelSpec | None:
    """Read the ``lidar_labels`` (or, by ``key``, ``camera_labels``) entry of a YAML file.

    The file is ``log.yaml`` or a converter config; None when the entry is absent.

    Raises:
        FewshotError: at ``where``: not a mapping, no ontology named, an unknown key (the
            message names the key path under ``key``).
    """
    if entry is None:
        return None
    return validate(PointLabelSpec, entry, where, prefix=key)


def read_point_labels(path: str | os.PathLike[str], num_points: int | None = None) -> np.ndarray:
    """Read a ``.label`` file: (N,) uint16 semantic ids (the low 16 bits of each uint32).

    Args:
        path: the file.
        num_points: the point count of its scan; checked when given.

    Raises:
        FewshotError: missing file, a size that is not whole uint32s, or a point count that
            differs from the scan's.
    """
    try:
        size = os.path.getsize(path)
        if size % 4:
            raise FewshotError(path, "not a .label file: its size is not a multiple of 4 bytes")
        raw = np.fromfile(path, dtype="<u4")
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except OSError as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    if num_points is not None and len(raw) != num_points:
        raise FewshotError(
            path, f"{len(raw)} labels, but its scan has {num_points} points (one label a point)"
        )
    return (raw & 0xFFFF).astype(np.uint16)


def check_label_file(label: Path, scan: Path) -> None:
    """A ``.label`` file must hold one uint32 per point of its scan (16-byte points).

    Checked from the file sizes alone, so a converter can refuse a mismatch before writing.

    Raises:
        FewshotError: the label file's size differs (the message names it).
    """
    points = os.path.getsize(scan) // 16
    size = os.path.getsize(label)
    if size != 4 * points:
        raise FewshotError(
            label,
            f"{size / 4:g} labels, but its scan {scan.name} has {points} points "
            "(one uint32 a point)",
        )


def label_remap(
    spec: PointLabelSpec,
    target: Ontology,
    where: str | os.PathLike[str],
    key: str = "lidar_labels",
) -> Remap:
    """The :class:`~fewshot_seg.core.ontology.Remap` from the labels' raw ids to ``target``.

    Args:
        spec: the log's ``lidar_labels`` (or ``camera_labels``) entry.
        target: the map's :class:`~fewshot_seg.core.ontology.Ontology`.
        where: the file named in errors (``log.yaml``).
        key: the entry's name in ``log.yaml``, for the errors.

    Raises:
        FewshotError: an unknown ontology or remap, a remap between other ontologies, or
            labels in another ontology than the map's with no remap named.
    """
    from fewshot_seg.core.ontology import IGNORE_INDEX, Remap, load_ontology, load_remap

    source = load_ontology(spec.ontology)
    if spec.remap is not None:
        remap = load_remap(spec.remap)
        if (remap.source.name, remap.target.name) != (source.name, target.name):
            raise FewshotError(
                where,
                f"{key}: remap {remap.name} maps {remap.source.name} -> "
                f"{remap.target.name}, not {source.name} -> {target.name}",
            )
        return remap
    if source.name != target.name:
        raise FewshotError(
            where,
            f"{key}: ids of ontology {source.name} need a 'remap' to {target.name}",
        )
    lut = np.full(max(256, int(source.ids.max()) + 1), -1, dtype=np.int16)
    lut[source.ids] = np.arange(len(source))
    if source.ignore_index is not None:
        lut[source.ignore_index] = IGNORE_INDEX
    return Remap(f"{source.name} (as is)", source, target, lut)
