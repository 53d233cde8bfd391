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
from fewshot_seg.formats.logs.files import label_count, scan_points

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

    def beside(self, where: str | os.PathLike[str]) -> PointLabelSpec:
        """This entry with relative paths looked up beside ``where``, the file giving them.

        See :func:`fewshot_seg.core.configs.resolve_beside`.
        """
        from fewshot_seg.core.configs import resolve_beside

        remap = None if self.remap is None else resolve_beside(self.remap, where)
        return self.model_copy(
            update={"ontology": resolve_beside(self.ontology, where), "remap": remap}
        )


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

    The ids are the dataset's own (SemanticKITTI's 0..259, 255 ``moving-motorcyclist``
    included); which of them means unlabelled is the ontology's ``unlabelled_id``.

    Args:
        path: the file.
        num_points: the point count of its scan; checked when given.

    Raises:
        FewshotError: missing file, a size that is not whole uint32s, or a point count that
            differs from the scan's (the message gives the file's size in bytes).
    """
    count = label_count(path, num_points)
    try:
        raw = np.fromfile(path, dtype="<u4")
    except OSError as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    if len(raw) != count:  # changed while being read
        raise FewshotError(path, f"read {len(raw)} labels, but the file has {count}")
    semantic: np.ndarray = (raw & 0xFFFF).astype(np.uint16)
    return semantic


def check_label_file(label: Path, scan: Path) -> None:
    """A ``.label`` file must hold one uint32 per point of its scan (16-byte points).

    Checked from the file sizes alone, so a converter can refuse a mismatch before writing.
    The scan is checked first: a truncated scan is the scan's fault, not its labels'.

    Raises:
        FewshotError: a scan that is no whole number of points (naming the scan), a label
            file that is no whole number of uint32s or holds another count (naming it).
    """
    label_count(label, scan_points(scan), f"its scan {scan.name}")


def label_remap(
    spec: PointLabelSpec,
    target: Ontology,
    *,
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
    unlabelled = source.unlabelled_values()
    lut = np.full(max(256, int(source.ids.max()) + 1, *(v + 1 for v in unlabelled)), -1, np.int16)
    lut[source.ids] = np.arange(len(source))
    lut[unlabelled] = IGNORE_INDEX
    return Remap(f"{source.name} (as is)", source, target, lut)
