"""The dataset folder: what ingest / remap / sparsify write and train / eval / stats read.

See docs/formats.md, "The dataset folder".

```
DATASET/
  dataset.yaml      # name, ontology, source, licence, default biome
  manifest.csv      # id,image,label,biome,source,split,source_label
  images/...        # images, copied or re-encoded
  labels/<id>.png   # 8-bit single-channel, values = ontology index, 255 = unlabelled
```

:func:`read_dataset` validates a folder and gives a :class:`Dataset`; :class:`DatasetWriter`
builds one in a temporary sibling and renames it into place only when complete.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import types
import unicodedata
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pydantic
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_write_text
from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology, load_ontology, ontology_from_dict
from fewshot_seg.core.schema import Schema, validate

MANIFEST_COLUMNS = ["id", "image", "label", "biome", "source", "split", "source_label"]
SPLITS = ("train", "val", "test", "")
_ID_PATTERN = re.compile(r"^[A-Za-z0-9._-]+$")


def plain_id(name: str) -> str:
    """A sample id usable as a file name everywhere, from a source file's name.

    Accents are dropped (``Sète`` -> ``Sete``) and any other character outside
    ``A-Z a-z 0-9 . _ -`` (spaces, slashes, ...) becomes ``_``. The original name stays in
    the manifest (``source_label``); two names that meet are an error of the caller.
    """
    ascii_name = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode("ascii")
    plain = re.sub(r"[^A-Za-z0-9._-]", "_", ascii_name).strip(".")
    return plain or "sample"


@dataclass
class DatasetInfo:
    """The contents of ``dataset.yaml``."""

    name: str
    ontology: str
    source: str = ""
    licence: str = ""
    biome: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The ``dataset.yaml`` mapping (the provenance in ``extra`` included)."""
        data = {
            "name": self.name,
            "ontology": self.ontology,
            "source": self.source,
            "licence": self.licence,
            "biome": self.biome,
        }
        data.update(self.extra)
        return data


@dataclass(frozen=True)
class Sample:
    """One manifest row, with ``image`` and ``label`` as absolute paths (label may be None)."""

    id: str
    image: Path
    label: Path | None
    biome: str
    source: str
    split: str
    source_label: str


@dataclass
class Dataset:
    """A validated dataset folder.

    Attributes:
        root: the folder.
        info: its ``dataset.yaml``.
        ontology: the ontology its label values index.
        manifest: one row per sample, columns :data:`MANIFEST_COLUMNS` (all strings).
    """

    root: Path
    info: DatasetInfo
    ontology: Ontology
    manifest: pd.DataFrame

    def __len__(self) -> int:
        return len(self.manifest)

    def samples(self, split: str | None = None) -> list[Sample]:
        """The samples in manifest order, optionally only those of one split."""
        rows = self.manifest if split is None else self.manifest[self.manifest["split"] == split]
        return [
            Sample(
                id=r["id"],
                image=self.root / r["image"],
                label=(self.root / r["label"]) if r["label"] else None,
                biome=r["biome"],
                source=r["source"],
                split=r["split"],
                source_label=r["source_label"],
            )
            for r in rows[MANIFEST_COLUMNS].to_dict("records")
        ]

    def read_label(self, sample: Sample) -> np.ndarray:
        """(H, W) uint8 class indices of a sample, checked against the ontology."""
        from fewshot_seg.formats.images import read_label

        if sample.label is None:
            raise FewshotError(self.root / "manifest.csv", f"sample {sample.id} has no label")
        label = read_label(sample.label)
        if label.dtype != np.uint8:
            raise FewshotError(sample.label, "label PNG must be 8-bit")
        check_label_values(label, self.ontology.num_classes, sample.label)
        return label

    def read_pair(self, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB image and (H, W) uint8 label of a sample, of equal size."""
        from fewshot_seg.formats.images import read_rgb

        rgb = read_rgb(sample.image)
        label = self.read_label(sample)
        check_label_fits_image(label, rgb, sample.label or sample.image)
        return rgb, label


def check_label_fits_image(
    label: np.ndarray | tuple[int, int],
    image: np.ndarray | tuple[int, int],
    where: str | os.PathLike[str],
) -> None:
    """Raise unless the (H, W) label and the (H, W, 3) image have the same size.

    Either may be given as its (height, width) instead of its pixels.
    """
    label_hw = label.shape[:2] if isinstance(label, np.ndarray) else tuple(label)
    image_hw = image.shape[:2] if isinstance(image, np.ndarray) else tuple(image)
    if label_hw != image_hw:
        raise FewshotError(
            where,
            f"label is {label_hw[1]}x{label_hw[0]}, its image {image_hw[1]}x{image_hw[0]}",
        )


def check_label_values(label: np.ndarray, num_classes: int, where: str | os.PathLike[str]) -> None:
    """Raise unless every value is a class index (< num_classes) or 255."""
    bad = (label >= num_classes) & (label != IGNORE_INDEX)
    if bad.any():
        values = ", ".join(str(v) for v in np.unique(label[bad])[:10])
        raise FewshotError(
            where, f"label values {values} are not classes 0..{num_classes - 1} or 255"
        )


class DatasetYaml(Schema):
    """``dataset.yaml``: what the dataset is; see docs/formats.md, "The dataset folder".

    Besides the keys below it holds the provenance its writers record (``remap``,
    ``ingest``, ``sparsify``, ``frames``, ...): free-form, kept in :attr:`DatasetInfo.extra`
    and written back by every tool that derives a dataset from this one.
    """

    model_config = pydantic.ConfigDict(extra="allow")

    name: str | None = None
    ontology: str
    source: str | None = ""
    licence: str | None = ""
    biome: str | None = ""
    # The ontology itself, so the dataset stays readable where the named YAML is unknown.
    ontology_classes: list[dict[str, Any]] | None = None


def _read_info(root: Path) -> tuple[DatasetInfo, Ontology]:
    path = root / "dataset.yaml"
    data = read_yaml_mapping(path)
    if "ontology" not in data:
        raise FewshotError(path, "missing 'ontology'")
    schema = validate(DatasetYaml, data, path, kind="dataset.yaml")
    known = {"name", "ontology", "source", "licence", "biome"}
    info = DatasetInfo(
        name=schema.name or root.name,
        ontology=schema.ontology,
        source=schema.source or "",
        licence=schema.licence or "",
        biome=schema.biome or "",
        extra={k: v for k, v in data.items() if k not in known},
    )
    # An inline ontology wins; otherwise the name is looked up in configs/ontologies.
    if schema.ontology_classes is not None:
        inline = {"name": info.ontology, "classes": schema.ontology_classes}
        ontology = ontology_from_dict(inline, path)
    else:
        ontology = load_ontology(info.ontology)
    return info, ontology


def read_dataset(path: str | os.PathLike[str], *, check_files: bool = True) -> Dataset:
    """Read and validate a dataset folder.

    Args:
        path: the dataset folder.
        check_files: also check that every image and label file named exists.

    Raises:
        FewshotError: missing folder or files, malformed YAML or CSV, missing columns,
            duplicate ids, unknown splits.
    """
    root = Path(path)
    if not root.is_dir():
        raise FewshotError(root, "no such dataset folder")
    info, ontology = _read_info(root)
    manifest_path = root / "manifest.csv"
    if not manifest_path.is_file():
        raise FewshotError(manifest_path, "no such file")
    try:
        manifest = pd.read_csv(manifest_path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise FewshotError(manifest_path, f"malformed CSV: {exc}") from None
    missing = [c for c in MANIFEST_COLUMNS if c not in manifest.columns]
    if missing:
        raise FewshotError(manifest_path, f"missing columns: {', '.join(missing)}")
    duplicated = manifest["id"][manifest["id"].duplicated()].unique()
    if len(duplicated):
        raise FewshotError(manifest_path, f"duplicate ids: {', '.join(duplicated[:5])}")
    bad_split = sorted(set(manifest["split"]) - set(SPLITS))
    if bad_split:
        raise FewshotError(manifest_path, f"unknown splits: {', '.join(bad_split)}")
    if check_files:
        for column in ("image", "label"):
            names = manifest[column][manifest[column] != ""]
            for name in names:
                if not (root / name).is_file():
                    raise FewshotError(root / name, f"no such file (named in {manifest_path})")
    return Dataset(root=root, info=info, ontology=ontology, manifest=manifest)


def amend_dataset(
    path: str | os.PathLike[str],
    *,
    name: str | None = None,
    extra: Mapping[str, Any] | None = None,
    source_labels: Sequence[str] | None = None,
) -> None:
    """Rename a written dataset folder, add provenance to it, or say where its labels came from.

    For a dataset made in stages (``fewshot synth frames-to-dataset``: copied, sparsified,
    remapped, each stage naming the one before as its ``source_label``), whose last stage
    knows its true origin only at the end.

    Args:
        path: the dataset folder (read and validated first).
        name: its new ``name`` in ``dataset.yaml``.
        extra: keys added to ``dataset.yaml`` (replacing ones of the same name).
        source_labels: the manifest's ``source_label`` column, one per sample in its order.

    Each of the two files is replaced atomically.

    Raises:
        FewshotError: not a dataset folder, or ``source_labels`` of another length.
    """
    dataset = read_dataset(path, check_files=False)
    info = dataset.info
    if name is not None or extra:
        info = DatasetInfo(
            name=info.name if name is None else name,
            ontology=info.ontology,
            source=info.source,
            licence=info.licence,
            biome=info.biome,
            extra={**info.extra, **(extra or {})},
        )
        text = yaml.safe_dump(info.to_dict(), sort_keys=False, allow_unicode=True)
        atomic_write_text(dataset.root / "dataset.yaml", text)
    if source_labels is not None:
        manifest = dataset.manifest.copy()
        if len(source_labels) != len(manifest):
            raise FewshotError(
                dataset.root / "manifest.csv",
                f"{len(source_labels)} source labels for {len(manifest)} samples",
            )
        manifest["source_label"] = list(source_labels)
        buffer = io.StringIO()
        manifest.to_csv(buffer, index=False)
        atomic_write_text(dataset.root / "manifest.csv", buffer.getvalue())


class DatasetWriter:
    """Write a dataset folder atomically.

    Use as a context manager. Files go into ``writer.root``, a temporary sibling of ``dst``
    (workers of a process pool may write there directly, by path); rows are added with
    :meth:`add`. On a clean exit the manifest and ``dataset.yaml`` are written and the folder
    is renamed to ``dst``; on an exception it is deleted and ``dst`` is untouched.

    Example:
        >>> with DatasetWriter("out", DatasetInfo("toy", "offroad6")) as w:  # doctest: +SKIP
        ...     image = w.image_relpath("a", ".jpg")
        ...     shutil.copyfile("photo.jpg", w.root / image)
        ...     w.add(id="a", image=image, label=w.write_label("a", label))
    """

    def __init__(
        self,
        dst: str | os.PathLike[str],
        info: DatasetInfo,
        *,
        overwrite: bool = False,
    ) -> None:
        self.dst = Path(dst)
        self.info = info
        self.rows: list[dict[str, str]] = []
        self._overwrite = overwrite
        self._context: contextlib.AbstractContextManager[Path] | None = None
        self.root = Path()

    def __enter__(self) -> DatasetWriter:
        self._context = atomic_directory(self.dst, overwrite=self._overwrite)
        self.root = self._context.__enter__()
        (self.root / "images").mkdir()
        (self.root / "labels").mkdir()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: types.TracebackType | None,
    ) -> bool:
        assert self._context is not None
        if exc_type is None:
            try:
                self._finish()
            except BaseException as error:
                self._context.__exit__(type(error), error, error.__traceback__)
                raise
        return bool(self._context.__exit__(exc_type, exc, tb))

    @staticmethod
    def label_relpath(sample_id: str) -> str:
        """``labels/<id>.png``, the label's path inside the dataset folder."""
        return f"labels/{sample_id}.png"

    @staticmethod
    def image_relpath(sample_id: str, suffix: str) -> str:
        """``images/<id><suffix>``, the image's path inside the dataset folder."""
        return f"images/{sample_id}{suffix.lower()}"

    def write_label(self, sample_id: str, label: np.ndarray) -> str:
        """Write ``labels/<id>.png``; returns the path relative to the dataset."""
        from fewshot_seg.formats.images import write_label

        rel = self.label_relpath(sample_id)
        write_label(self.root / rel, label)
        return rel

    def add(self, **row: str) -> None:
        """Add a manifest row; missing columns are empty, ``biome`` defaults to the info's."""
        unknown = set(row) - set(MANIFEST_COLUMNS)
        if unknown:
            raise ValueError(f"unknown manifest columns: {sorted(unknown)}")
        full = {c: str(row.get(c, "") or "") for c in MANIFEST_COLUMNS}
        if not full["biome"]:
            full["biome"] = self.info.biome
        if not _ID_PATTERN.match(full["id"]):
            raise FewshotError(self.dst, f"sample id {full['id']!r} is not a plain file name")
        if full["split"] not in SPLITS:
            raise FewshotError(self.dst, f"sample {full['id']}: unknown split {full['split']!r}")
        self.rows.append(full)

    def _finish(self) -> None:
        frame = pd.DataFrame(self.rows, columns=MANIFEST_COLUMNS)
        duplicated = frame["id"][frame["id"].duplicated()].unique()
        if len(duplicated):
            raise FewshotError(self.dst, f"duplicate sample ids: {', '.join(duplicated[:5])}")
        buffer = io.StringIO()
        frame.to_csv(buffer, index=False)
        (self.root / "manifest.csv").write_text(buffer.getvalue(), encoding="utf-8")
        info = self.info.to_dict()
        (self.root / "dataset.yaml").write_text(
            yaml.safe_dump(info, sort_keys=False, allow_unicode=True), encoding="utf-8"
        )
