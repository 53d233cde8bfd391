"""`fewshot ingest`: a labelling-tool export -> a dataset folder (docs/labels.md).

The export is read by :mod:`label_tools`; each labelled image is looked up under the images
folder (by its path in the export, then by file name, then by name without extension), copied
into the dataset unchanged and its class-index mask written as ``labels/<id>.png``. Images of
a CVAT project's subsets are ``<subset>/<name>``: their ids keep the subset and their split
comes from it. Any bad input (unknown label names, missing images, a size mismatch, a
malformed export, an element no reader understands unless skipped) ends the ingest with one
:class:`~fewshot_seg.core.errors.FewshotError` and nothing written; otherwise an
:class:`IngestSummary` says what was written, read and skipped.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology, load_ontology
from fewshot_seg.formats.dataset import SPLITS, DatasetInfo, DatasetWriter, plain_id
from fewshot_seg.formats.images import image_size, write_label
from label_tools import FORMATS, ReadReport, load_class_map, read_export
from label_tools.label_studio import UPLOAD_PREFIX

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
ProgressCallback = Callable[[int, int], None]
# CVAT project subsets -> manifest splits, matched case-insensitively; other subsets get no
# split (the subset stays in the sample id and in dataset.yaml) unless --split maps them.
SUBSET_SPLITS = {
    "train": "train",
    "training": "train",
    "val": "val",
    "valid": "val",
    "validation": "val",
    "test": "test",
    "testing": "test",
}


@dataclass(frozen=True)
class IngestOptions:
    """Options of :func:`ingest_export`.

    Attributes:
        label_map: YAML mapping export names to ontology classes or ``ignore``.
        biome: the ``biome`` column of every sample.
        stroke_width: thickness of lines and points, in pixels.
        background: ``cvat-mask`` only: ``ignore`` (255) or the class background becomes.
        colours: ``masks`` only: colour table YAML (default: the ontology's colours).
        overwrite: replace an existing destination.
        skip_unknown: skip (and count) export elements no reader understands, instead of
            failing.
        splits: ``SPLIT`` (every sample's split) or ``SUBSET=SPLIT`` (the split of one CVAT
            subset) entries, overriding :data:`SUBSET_SPLITS`.
    """

    label_map: str | os.PathLike[str] | None = None
    biome: str = ""
    stroke_width: float = 5.0
    background: str = "ignore"
    colours: str | os.PathLike[str] | None = None
    overwrite: bool = False
    skip_unknown: bool = False
    splits: tuple[str, ...] = ()


@dataclass(frozen=True)
class IngestSummary:
    """What an ingest wrote and read.

    Attributes:
        images: samples written.
        report: the reader's counts (read, skipped, not written, per kind).
        splits: samples per split (``""``: none).
    """

    images: int
    report: ReadReport
    splits: dict[str, int]

    def line(self) -> str:
        """One line: images written, then what was read and skipped.

        Images are counted by split, if any has one.
        """
        text = f"{self.images} images"
        if set(self.splits) != {""}:
            listed = ", ".join(f"{k or 'no split'} {n}" for k, n in sorted(self.splits.items()))
            text += f" ({listed})"
        return f"{text}; {self.report.summary()}"


def parse_splits(entries: tuple[str, ...]) -> tuple[str | None, dict[str, str]]:
    """``--split`` entries -> (the split of every sample or None, {subset: split}).

    Raises:
        FewshotError: a split outside train, val, test; two global splits.
    """
    every: str | None = None
    by_subset: dict[str, str] = {}
    for entry in entries:
        subset, _, split = entry.rpartition("=")
        if split not in SPLITS or not split:
            raise FewshotError("--split", f"{entry!r}: the split must be train, val or test")
        if not _:
            if every is not None and every != split:
                raise FewshotError("--split", f"given twice: {every!r} and {split!r}")
            every = split
        else:
            by_subset[subset] = split
    return every, by_subset


def subset_split(subset: str, every: str | None, by_subset: dict[str, str]) -> str:
    """The manifest split of a CVAT subset (``""`` for an image of no subset)."""
    if every is not None:
        return every
    if subset in by_subset:
        return by_subset[subset]
    return SUBSET_SPLITS.get(subset.lower(), "")


def flat_id(rel: str) -> str:
    """A manifest id from a relative path without extension.

    Sub-folders are joined by ``__``, then :func:`~fewshot_seg.formats.dataset.plain_id`
    (accents dropped, other characters than letters, digits and ``._-`` replaced by ``_``).
    """
    return plain_id(rel.replace("/", "__"))


class ImageIndex:
    """Every image file under a folder, found by relative path, name, or name sans suffix."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FewshotError(self.root, "no such images folder")
        self.by_key: dict[str, list[Path]] = {}
        for path in sorted(self.root.rglob("*")):
            if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
                continue
            rel = PurePosixPath(path.relative_to(self.root).as_posix())
            for key in {str(rel), rel.name, str(rel.with_suffix("")), rel.stem}:
                self.by_key.setdefault(key, []).append(path)

    def find(self, name: str) -> Path | None:
        """The image an export calls ``name``; None when absent.

        Raises:
            FewshotError: the name matches several files.
        """
        rel = PurePosixPath(name.replace("\\", "/").lstrip("/"))
        candidates = [str(rel), rel.name, str(rel.with_suffix("")), rel.stem]
        stripped = UPLOAD_PREFIX.match(rel.name)  # Label Studio's upload prefix
        if stripped:
            candidates += [stripped.group(1), PurePosixPath(stripped.group(1)).stem]
        for key in candidates:
            found = self.by_key.get(key)
            if found:
                unique = sorted(set(found))
                if len(unique) > 1:
                    listed = ", ".join(str(p.relative_to(self.root)) for p in unique[:3])
                    raise FewshotError(self.root, f"image {name!r} is ambiguous: {listed}")
                return unique[0]
        return None

    def sample_id(self, path: Path) -> str:
        """A manifest id from the image's path under the folder (sub-folders joined by __)."""
        return flat_id(path.relative_to(self.root).with_suffix("").as_posix())

    def size(self, name: str) -> tuple[int, int] | None:
        """(height, width) of the image an export calls ``name``; None when absent."""
        path = self.find(name)
        if path is None:
            return None
        width, height = image_size(path)
        return height, width


def _write_sample(
    root: Path, label_rel: str, label: np.ndarray, image: Path, image_rel: str
) -> None:
    write_label(root / label_rel, label)
    shutil.copyfile(image, root / image_rel)


def _dataset_info(
    fmt: str,
    export: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    ontology: str | os.PathLike[str],
    onto: Ontology,
    options: IngestOptions,
) -> DatasetInfo:
    """The ``dataset.yaml`` of an ingest: where its labels came from and how they were read."""
    bare_name = not str(ontology).endswith((".yaml", ".yml")) and os.sep not in str(ontology)
    extra: dict = {"ingest": {"format": fmt, "export": Path(export).name}}
    if fmt in ("cvat-xml", "labelme", "label-studio"):
        extra["ingest"]["stroke_width"] = options.stroke_width
    if not bare_name:
        # A YAML given by path may not exist where the dataset is read: keep it inline.
        extra["ontology_classes"] = onto.to_dict()["classes"]
    return DatasetInfo(
        name=Path(dst).name, ontology=onto.name, source=fmt, biome=options.biome, extra=extra
    )


def _check_size(export: str | os.PathLike[str], name: str, label: np.ndarray, image: Path) -> None:
    """An export's mask must have its image's size."""
    width, height = image_size(image)
    if label.shape != (height, width):
        raise FewshotError(
            export,
            f"image {name}: labels are {label.shape[1]}x{label.shape[0]} but "
            f"{image} is {width}x{height}",
        )


@dataclass
class _Claims:
    """Which sample id and which image file each export name took: no two names share one.

    Attributes:
        export: the export, named in the errors.
        root: the images folder.
        ids: sample id -> the export name that became it.
        images: image file -> the export name that is it.
    """

    export: str | os.PathLike[str]
    root: Path
    ids: dict[str, str] = field(default_factory=dict)
    images: dict[Path, str] = field(default_factory=dict)

    def claim(self, name: str, image: Path, sample_id: str) -> None:
        """Record that ``name`` is ``image`` and becomes ``sample_id``.

        Raises:
            FewshotError: the id or the image is already another name's.
        """
        if sample_id in self.ids:
            raise FewshotError(
                self.export,
                f"{self.ids[sample_id]!r} and {name!r} both become sample {sample_id!r} "
                "(the same image twice, or images differing only in extension)",
            )
        if image in self.images:
            raise FewshotError(
                self.export,
                f"{self.images[image]!r} and {name!r} are both the image "
                f"{image.relative_to(self.root)} (give --images the folder that holds "
                "the subsets' folders)",
            )
        self.images[image] = name
        self.ids[sample_id] = name


def ingest_export(
    fmt: str,
    export: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    images: str | os.PathLike[str],
    ontology: str | os.PathLike[str],
    options: IngestOptions = IngestOptions(),
    progress: ProgressCallback | None = None,
) -> IngestSummary:
    """Ingest a labelling-tool export into a dataset folder.

    Args:
        fmt: one of :data:`label_tools.FORMATS`.
        export: the export file or folder (zips are read in place).
        dst: the dataset folder to write.
        images: the folder holding the labelled images.
        ontology: ontology name or YAML path; label values are its class indices.
        options: label map, biome, stroke width, background, colour table, overwrite,
            skipping unknown elements, splits.
        progress: called as ``progress(done, total)`` (total 0: unknown).

    Returns:
        The samples written and the reader's counts.

    Raises:
        FewshotError: unknown format, label names or images, malformed export, unknown
            elements (without ``skip_unknown``), image and label sizes that differ. ``dst``
            is then left as it was.
    """
    if fmt not in FORMATS:
        raise FewshotError(fmt, f"unknown format (known: {', '.join(FORMATS)})")
    if not Path(export).exists():
        raise FewshotError(export, "no such file or folder")
    refuse_output_inside_inputs(dst, [export, images, options.label_map, options.colours])
    every, by_subset = parse_splits(options.splits)
    onto = load_ontology(ontology)
    classes = load_class_map(onto, options.label_map)
    index = ImageIndex(images)
    info = _dataset_info(fmt, export, dst, ontology, onto, options)
    report = ReadReport(skip_unknown=options.skip_unknown)
    reader = read_export(
        fmt,
        export,
        classes,
        stroke_width=options.stroke_width,
        background=options.background,
        colours=options.colours,
        report=report,
        image_size=index.size,
    )
    missing: list[str] = []
    claims = _Claims(export, index.root)
    splits: dict[str, int] = {}
    subsets: dict[str, str] = {}
    with (
        DatasetWriter(dst, info, overwrite=options.overwrite) as writer,
        ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool,
    ):
        pending: list[Future] = []
        for name, label in reader:
            image = index.find(name)
            if image is None:
                missing.append(name)
                continue
            if missing:
                continue  # the ingest fails anyway; keep reading only to name them all
            _check_size(export, name, label, image)
            subset = report.subsets.get(name)
            if subset is None:
                sample_id, split = index.sample_id(image), every or ""
            else:  # <subset>/<name>: unique across subsets wherever the file was found
                sample_id = flat_id(str(PurePosixPath(name).with_suffix("")))
                split = subsets[subset] = subset_split(subset, every, by_subset)
            claims.claim(name, image, sample_id)
            label_rel = writer.label_relpath(sample_id)
            image_rel = writer.image_relpath(sample_id, image.suffix)
            pending.append(
                pool.submit(_write_sample, writer.root, label_rel, label, image, image_rel)
            )
            writer.add(id=sample_id, image=image_rel, label=label_rel, source=fmt, split=split)
            splits[split] = splits.get(split, 0) + 1
            if progress:
                progress(len(claims.ids), 0)
        if missing:
            listed = ", ".join(missing[:5]) + (f" (+{len(missing) - 5} more)" * (len(missing) > 5))
            raise FewshotError(export, f"images not found under {images}: {listed}")
        if not claims.ids:
            raise FewshotError(export, f"no labelled images in the export ({report.summary()})")
        if subsets:
            info.extra["ingest"]["subsets"] = dict(sorted(subsets.items()))
        for future in pending:
            future.result()
    return IngestSummary(len(claims.ids), report, splits)
