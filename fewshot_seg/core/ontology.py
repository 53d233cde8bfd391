"""Ontologies (class lists) and remaps between them, read from YAML.

See docs/formats.md, "Ontologies and remaps".

An :class:`Ontology` is an ordered list of class names with display colours and, for the
raw ontologies of source datasets, the id each class has in that dataset's label files. A
:class:`Remap` turns raw ids into target indices through a lookup table.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic

from fewshot_seg.core.configs import read_yaml_mapping, resolve_beside, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Schema, validate

IGNORE_INDEX = 255
"""Label value for "unlabelled / ignore" in every label PNG of this project."""

MAX_RAW_ID = 0xFFFF
"""The largest raw id: point labels keep the class in 16 bits (SemanticKITTI encoding), and
source label PNGs are at most 16-bit."""

_UNKNOWN = -1  # lookup-table entry for a raw value that is in no row of the remap table


def normalise_class_name(name: str) -> str:
    """Lower-case, spaces and hyphens to underscores: "High Vegetation" -> "high_vegetation"."""
    return "_".join(str(name).strip().lower().replace("-", " ").split())


@dataclass(frozen=True)
class Ontology:
    """An ordered set of classes.

    Attributes:
        name: the ontology's name (``offroad6``, ``ours10``, ``yamaha``, ...).
        classes: class names; the position is the class index used by models and metrics.
        colors: (C, 3) uint8 RGB display colour per class.
        ids: (C,) int64 raw value of each class in label files. For the project's own
            ontologies this is ``arange(C)``; for source datasets their raw id / palette index.
        path: the YAML file it was read from, for error messages.
        ignore_index: the label value meaning "unlabelled" (255 for the project's own
            ontologies; None for raw source ontologies, where every value is a class).
        off_map: the classes a semantic voxel map cannot hold (``map: false`` in the YAML):
            sky, which no LiDAR return comes from.
        surface: the classes that lie on the terrain (``surface: true`` in the YAML: ground,
            water): a LiDAR return standing well above the terrain is none of them
            (docs/mapping.md, "Surface classes").
        unlabelled_id: the raw id that means "unlabelled" in the dataset's own label files
            (SemanticKITTI's 0 ``unlabeled``), which may be a class's id too; None when the
            dataset has none. Raw ids are 16-bit, so 255 is an ordinary id where
            ``ignore_index`` is None.
    """

    name: str
    classes: tuple[str, ...]
    colors: np.ndarray
    ids: np.ndarray
    path: str = ""
    description: str = ""
    ignore_index: int | None = None
    off_map: tuple[str, ...] = ()
    unlabelled_id: int | None = None
    surface: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.classes)

    @property
    def num_classes(self) -> int:
        """The number of classes C (model outputs, metric rows)."""
        return len(self.classes)

    def index(self, name: str) -> int:
        """Class index of ``name`` (normalised as in :func:`normalise_class_name`)."""
        key = normalise_class_name(name)
        try:
            return self.classes.index(key)
        except ValueError:
            raise FewshotError(
                self.path or self.name,
                f"no class {name!r} in ontology {self.name} (classes: {', '.join(self.classes)})",
            ) from None

    @property
    def map_classes(self) -> np.ndarray:
        """(C,) bool: the classes a voxel map may hold (every class but :attr:`off_map`)."""
        return np.array([c not in self.off_map for c in self.classes], dtype=bool)

    @property
    def surface_classes(self) -> np.ndarray:
        """(C,) bool: the classes that lie on the terrain (:attr:`surface`)."""
        return np.array([c in self.surface for c in self.classes], dtype=bool)

    def palette(self) -> np.ndarray:
        """(256, 3) uint8 colour per label value below 256; unknown values are black.

        255 is black too unless a class has that raw id (``ignore_index`` None).
        """
        lut = np.zeros((256, 3), dtype=np.uint8)
        lut[self.ids[self.ids < 256]] = self.colors[self.ids < 256]
        return lut

    def colorize(self, label: np.ndarray) -> np.ndarray:
        """RGB picture of a label map.

        Args:
            label: (H, W) uint8 class indices (255 = unlabelled).

        Returns:
            (H, W, 3) uint8 RGB; unlabelled pixels are black.
        """
        rgb: np.ndarray = self.palette()[label]
        return rgb

    def unlabelled_values(self) -> list[int]:
        """The raw values that mean "unlabelled": ``ignore_index`` and ``unlabelled_id``."""
        return [v for v in (self.ignore_index, self.unlabelled_id) if v is not None]

    def to_dict(self) -> dict[str, Any]:
        """The YAML-ready form, as written into checkpoints and dataset folders."""
        return {
            "name": self.name,
            **({"ignore_index": self.ignore_index} if self.ignore_index is not None else {}),
            **({"unlabelled_id": self.unlabelled_id} if self.unlabelled_id is not None else {}),
            "classes": [
                {
                    "id": int(i),
                    "name": n,
                    "color": [int(v) for v in c],
                    **({"map": False} if n in self.off_map else {}),
                    **({"surface": True} if n in self.surface else {}),
                }
                for i, n, c in zip(self.ids, self.classes, self.colors, strict=True)
            ],
        }


def _color(value: Any) -> Any:
    if (
        not isinstance(value, list | tuple)
        or len(value) != 3
        or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in value)
    ):
        raise ValueError("color must be three integers 0..255")
    return value


def _raw_id(value: Any) -> Any:
    if value is not None and (
        not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_RAW_ID
    ):
        raise ValueError(f"id must be an integer 0..{MAX_RAW_ID}")
    return value


class ClassEntry(Schema):
    """One entry of an ontology's ``classes:``; ``id`` left out is the entry's position.

    ``map: false`` marks a class a semantic voxel map cannot hold (sky: no LiDAR return
    comes from it); ``surface: true`` a class that lies on the terrain (ground, water), which
    a LiDAR return standing well above the terrain cannot be.
    """

    name: str
    color: Annotated[tuple[int, int, int], pydantic.BeforeValidator(_color)] = (0, 0, 0)
    id: Annotated[int | None, pydantic.BeforeValidator(_raw_id)] = None
    map: bool = True
    surface: bool = False


class OntologySchema(Schema):
    """An ontology YAML (``configs/ontologies/``): see docs/formats.md, "Ontologies and remaps"."""

    name: str | None = None
    description: str = ""
    ignore_index: Literal[255] | None = None
    classes: list[ClassEntry]
    unlabelled_id: Annotated[int | None, pydantic.BeforeValidator(_raw_id)] = None

    @pydantic.field_validator("classes")
    @classmethod
    def _distinct(cls, value: list[ClassEntry]) -> list[ClassEntry]:
        if not value:
            raise ValueError("an ontology needs a non-empty 'classes' list")
        names: list[object] = [normalise_class_name(c.name) for c in value]
        ids: list[object] = [i if c.id is None else c.id for i, c in enumerate(value)]
        for what, values in (("name", names), ("id", ids)):
            duplicated = sorted({str(v) for v in values if values.count(v) > 1})
            if duplicated:
                raise ValueError(f"duplicate class {what}s: {', '.join(duplicated)}")
        return value

    @pydantic.model_validator(mode="after")
    def _ignore_index_is_no_class(self) -> OntologySchema:
        """With ``ignore_index: 255``, 255 means unlabelled: no class may have that id."""
        if self.ignore_index is not None:
            for position, entry in enumerate(self.classes):
                if entry.id == self.ignore_index:
                    raise ValueError(
                        f"classes[{position}].id: {entry.id} is the ontology's ignore_index "
                        "(unlabelled); leave ignore_index out where it is a class's id"
                    )
        return self


def ontology_from_dict(data: dict[str, Any], path: str | os.PathLike[str] = "") -> Ontology:
    """Build an :class:`Ontology` from its YAML mapping (see ``configs/ontologies/``).

    Raises:
        FewshotError: at ``path``, naming the bad key (``classes[2].color``) and what is wrong.
    """
    where = str(path) or "ontology"
    schema = validate(OntologySchema, data, where, kind="ontology")
    classes = schema.classes
    return Ontology(
        name=schema.name or Path(where).stem,
        classes=tuple(normalise_class_name(c.name) for c in classes),
        colors=np.asarray([c.color for c in classes], dtype=np.uint8).reshape(-1, 3),
        ids=np.asarray([i if c.id is None else c.id for i, c in enumerate(classes)], np.int64),
        path=str(path),
        description=schema.description,
        ignore_index=schema.ignore_index,
        off_map=tuple(normalise_class_name(c.name) for c in classes if not c.map),
        unlabelled_id=schema.unlabelled_id,
        surface=tuple(normalise_class_name(c.name) for c in classes if c.surface),
    )


def load_ontology(name_or_path: str | os.PathLike[str]) -> Ontology:
    """Read an ontology by name (``configs/ontologies/<name>.yaml``) or YAML path."""
    path = resolve_config("ontologies", name_or_path)
    return ontology_from_dict(read_yaml_mapping(path), path)


@dataclass(frozen=True)
class Remap:
    """A remap table from a source ontology to a target ontology.

    Attributes:
        name: the remap's name (``yamaha``, ``rellis``, ``ours10``).
        source, target: the two ontologies.
        lut: int16 lookup table indexed by raw value: target index, 255 for ignore, -1 for a
            value in no row of the table (an error when it occurs).
        config: the whole YAML mapping (layout, protocols, licence, ... for source readers).
    """

    name: str
    source: Ontology
    target: Ontology
    lut: np.ndarray
    path: str = ""
    config: dict[str, Any] = field(default_factory=dict)

    def apply(self, raw: np.ndarray, where: str | os.PathLike[str] = "") -> np.ndarray:
        """Remap raw label values to target indices.

        Args:
            raw: (H, W) uint8 or uint16 raw ids.
            where: the file the values came from, named in the error.

        Returns:
            (H, W) uint8 target indices, 255 where the table says ignore.

        Raises:
            FewshotError: a value is in no row of the table (the error lists the values).
        """
        if raw.dtype == np.uint8 and raw.ndim == 2:
            # cv2.LUT is a table lookup an order of magnitude faster than numpy fancy
            # indexing; a second table marks the values that are in some row.
            import cv2

            values_lut, known_lut, bound = self._uint8_tables()
            mapped = cv2.LUT(raw, values_lut)
            # Known ids 0..bound-1 (YCOR's palette): a max is cheaper than a second lookup.
            if bound and int(raw.max()) < bound:
                return mapped
            if not bound and cv2.countNonZero(cv2.LUT(raw, known_lut)) == raw.size:
                return mapped
            unknown = self.lut[raw] < 0
        else:
            values = np.asarray(raw, dtype=np.int64)
            in_range = (values >= 0) & (values < self.lut.shape[0])
            mapped = np.where(in_range, self.lut[np.clip(values, 0, self.lut.shape[0] - 1)], -1)
            unknown = mapped < 0
            if not unknown.any():
                return mapped.astype(np.uint8)
        found = ", ".join(str(v) for v in np.unique(np.asarray(raw)[unknown])[:20])
        raise FewshotError(
            where or self.path, f"raw label values in no row of remap {self.name}: {found}"
        )

    def _uint8_tables(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The uint8 fast path's lookup tables.

        Returns:
            (256,) uint8 target value and (256,) uint8 "is in a row" flag per raw value, and
            K when exactly the raw values 0..K-1 are in a row (else 0).
        """
        head = self.lut[:256]
        known = head >= 0
        count = int(known.sum())
        bound = count if known[:count].all() and count < 256 else 0
        return np.where(known, head, 0).astype(np.uint8), known.astype(np.uint8), bound


class RemapSchema(Schema):
    """A remap YAML (``configs/remaps/``): see docs/formats.md, "Ontologies and remaps".

    ``layout`` (where a release keeps its files) and ``protocols`` (named presets) are read
    by :mod:`fewshot_seg.labels.sources` and :mod:`fewshot_seg.labels.remap`; ``biome``,
    ``licence`` and ``dataset_source`` fill the dataset folder's columns.
    """

    name: str | None = None
    description: str = ""
    source: str
    target: str
    mapping: dict[str, list[str]]
    dataset_source: str = ""
    licence: str = ""
    biome: str = ""
    layout: dict[str, Any] = {}
    protocols: dict[str, Any] = {}


def remap_from_dict(data: dict[str, Any], path: str | os.PathLike[str] = "") -> Remap:
    """Build a :class:`Remap` from its YAML mapping (see ``configs/remaps/``).

    ``source`` and ``target`` given as relative paths are looked up beside ``path`` first
    (a remap copied with its ontologies reads from anywhere), then from the working folder.
    The source ontology's unlabelled values (``ignore_index``, ``unlabelled_id``) become
    255 without a row; a class with the ``unlabelled_id`` may only be in the ``ignore`` row.

    Raises:
        FewshotError: a bad key, an unknown class, a source class in two rows, the unlabelled
            class mapped to a class.
    """
    where = str(path) or "remap"
    for key in ("source", "target", "mapping"):
        if key not in data:
            raise FewshotError(where, f"a remap needs '{key}'")
    schema = validate(RemapSchema, data, where, kind="remap")
    source = load_ontology(resolve_beside(schema.source, path))
    target = load_ontology(resolve_beside(schema.target, path))
    unlabelled = source.unlabelled_values()
    size = max(256, int(source.ids.max()) + 1, *(v + 1 for v in unlabelled))
    lut = np.full(size, _UNKNOWN, dtype=np.int16)
    lut[unlabelled] = IGNORE_INDEX  # unlabelled stays unlabelled
    seen: dict[str, str] = {}
    for target_name, source_names in schema.mapping.items():
        if normalise_class_name(target_name) == "ignore":
            value = IGNORE_INDEX
        else:
            value = target.index(target_name)
        for source_name in source_names:
            key = normalise_class_name(source_name)
            if key in seen:
                raise FewshotError(
                    where, f"source class {key} is in two rows ({seen[key]}, {target_name})"
                )
            seen[key] = str(target_name)
            raw = int(source.ids[source.index(key)])
            if raw in unlabelled and value != IGNORE_INDEX:
                raise FewshotError(
                    where,
                    f"source class {key} (id {raw}) is {source.name}'s unlabelled id: "
                    f"it can only be ignored, not mapped to {target_name}",
                )
            lut[raw] = value
    return Remap(
        name=schema.name or Path(where).stem,
        source=source,
        target=target,
        lut=lut,
        path=str(path),
        config=data,
    )


def load_remap(name_or_path: str | os.PathLike[str]) -> Remap:
    """Read a remap table by name (``configs/remaps/<name>.yaml``) or YAML path."""
    path = resolve_config("remaps", name_or_path)
    return remap_from_dict(read_yaml_mapping(path), path)
