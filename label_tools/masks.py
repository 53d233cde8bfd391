"""Mask PNGs: one label image per photo, named after it.

``frame_0001.png`` is the mask of ``frame_0001.jpg``.

* Index PNGs (8-bit grey or palette): pixel values are ontology class indices, 255
  unlabelled; or, with a colour table, the values the table lists.
* Colour PNGs (RGB / RGBA): each colour is matched exactly to the colour table, by default
  the ontology's display colours.

The colour table YAML maps label names (matched like any export name, ``--label-map``
included) to an ``[r, g, b]`` colour or an index value; ``ignore`` lists colours that mean
unlabelled::

    Rock: [255, 0, 0]
    Grass: 7
    ignore: [[0, 0, 0], [255, 255, 255]]   # several colours (or index values: [0, 254])

A list of exactly three numbers is always one colour.

JPEG masks are refused: lossy compression invents colours at every edge.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pydantic
from PIL import Image, UnidentifiedImageError

from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX, normalise_class_name
from fewshot_seg.core.schema import validate
from label_tools.names import IGNORE_NAME, ClassMap
from label_tools.report import ReadReport

_JPEG_MAGIC = b"\xff\xd8\xff"
_MASK_SUFFIXES = (".png", ".jpg", ".jpeg")


class ColourTable:
    """Colour codes (24-bit RGB) and index values -> class indices (255 = unlabelled)."""

    def __init__(self, colours: dict[int, int], indices: dict[int, int]) -> None:
        self.colours = colours
        self.indices = indices


def default_colour_table(classes: ClassMap) -> ColourTable:
    """The ontology's own display colours; index PNGs hold class indices directly."""
    colours = {
        (int(r) << 16) | (int(g) << 8) | int(b): i
        for i, (r, g, b) in enumerate(classes.ontology.colors)
    }
    return ColourTable(colours, {})


def _byte(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 255


def _codes(spec: Any) -> list[int | tuple[int, int, int]]:
    """One entry's index values (ints) and colours (RGB triples).

    A list of three numbers is one colour; other lists give several colours / indices.
    """
    is_colour = isinstance(spec, list) and len(spec) == 3 and not isinstance(spec[0], list)
    entries = spec if isinstance(spec, list) and not is_colour else [spec]
    codes: list[int | tuple[int, int, int]] = []
    for entry in entries:
        if _byte(entry):
            codes.append(entry)
        elif isinstance(entry, list) and len(entry) == 3 and all(_byte(v) for v in entry):
            codes.append((entry[0], entry[1], entry[2]))
        else:
            raise ValueError("expected [r, g, b] or an index 0..255")
    return codes


class ColourTableYaml(pydantic.RootModel[dict[str, list[int | tuple[int, int, int]]]]):
    """The colour table YAML (see the module docstring): label name -> codes."""

    model_config = pydantic.ConfigDict(frozen=True, coerce_numbers_to_str=True)

    @pydantic.field_validator("root", mode="before")
    @classmethod
    def _entries(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value
        codes = {}
        for name, spec in value.items():
            try:
                codes[name] = _codes(spec)
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None
        return codes


def load_colour_table(path: str | os.PathLike[str], classes: ClassMap) -> ColourTable:
    """Read a colour table YAML (see the module docstring).

    Raises:
        FewshotError: a malformed entry, a colour or index given twice, an unknown name.
    """
    data = validate(ColourTableYaml, read_yaml_mapping(path), path, kind="colour table")
    colours: dict[int, int] = {}
    indices: dict[int, int] = {}
    for name, codes in data.root.items():
        value = (
            IGNORE_INDEX if normalise_class_name(name) == IGNORE_NAME else classes.index(name, path)
        )
        for code in codes:
            if isinstance(code, tuple):
                table, key = colours, (code[0] << 16) | (code[1] << 8) | code[2]
            else:
                table, key = indices, code
            if key in table and table[key] != value:
                shown = list(code) if isinstance(code, tuple) else code
                raise FewshotError(path, f"{name}: {shown} is already given to another class")
            table[key] = value
    return ColourTable(colours, indices)


def mask_files(export: str | os.PathLike[str]) -> tuple[Path, list[Path]]:
    """(root, mask files): the export folder's PNG / JPEG files, or the one file."""
    root = Path(export)
    if root.is_file():
        return root.parent, [root]
    if not root.is_dir():
        raise FewshotError(root, "no such file or folder")
    files = sorted(p for p in root.rglob("*") if p.suffix.lower() in _MASK_SUFFIXES)
    if not files:
        raise FewshotError(root, "no mask PNGs")
    return root, files


def _describe(value: int, what: str) -> str:
    return f"({value >> 16},{(value >> 8) & 255},{value & 255})" if what == "colour" else str(value)


def lookup_codes(
    keys: np.ndarray,
    codes: np.ndarray,
    values: np.ndarray,
    *,
    report: ReadReport,
    path: str | os.PathLike[str],
    what: str,
    table: str,
) -> np.ndarray:
    """Class indices of pixel codes (24-bit colours or index values) through a sorted table.

    Args:
        keys: (...) int64 codes of the pixels.
        codes: (K,) sorted int64 codes of the table.
        values: (K,) uint8 class indices of the codes.
        report: a code in no entry is an unknown element (an error naming the code and
            ``path``, or with ``skip_unknown`` its pixels 255 and the code counted).
        path: the mask file (named in errors).
        what: ``colour`` or ``index``.
        table: the table's name in messages.

    Returns:
        (...) uint8 class indices.
    """
    if codes.size == 0:
        raise FewshotError(path, f"{what} mask but {table} lists no {what}s")
    position = np.clip(np.searchsorted(codes, keys), 0, len(codes) - 1)
    matched = codes[position] == keys
    out = values[position]
    if not matched.all():
        for value in np.unique(keys[~matched]):
            described = _describe(int(value), what)
            report.unknown(path, f"{what} {described} not in {table}", f"{what} not in {table}")
        out[~matched] = IGNORE_INDEX
    return out


def _lookup(
    keys: np.ndarray, table: dict[int, int], path: Path, what: str, report: ReadReport
) -> np.ndarray:
    codes = np.array(sorted(table), dtype=np.int64)
    values = np.array([table[c] for c in codes], dtype=np.uint8)
    return lookup_codes(
        keys, codes, values, report=report, path=path, what=what, table="the colour table"
    )


def decode_mask(
    path: Path, classes: ClassMap, table: ColourTable, *, report: ReadReport | None = None
) -> np.ndarray:
    """One mask file -> (H, W) uint8 class indices (255 unlabelled).

    Values in no table entry are unknown elements of ``report``.
    """
    report = ReadReport() if report is None else report
    with open(path, "rb") as handle:
        head = handle.read(3)
    if path.suffix.lower() in (".jpg", ".jpeg") or head == _JPEG_MAGIC:
        raise FewshotError(path, "JPEG masks are refused (compression invents colours); use PNG")
    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            if mode == "LA":  # grey + alpha: the grey values are the indices
                im, mode = im.convert("L"), "L"
            array = np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise FewshotError(path, f"not a readable PNG: {exc}") from None
    if mode in ("L", "P") and array.ndim == 2:
        if table.indices:
            return _lookup(array.astype(np.int64), table.indices, path, "index", report)
        bad = (array >= classes.ontology.num_classes) & (array != IGNORE_INDEX)
        if bad.any():
            last = classes.ontology.num_classes - 1
            for value in np.unique(array[bad]):
                report.unknown(
                    path,
                    f"index {value} is no class 0..{last} nor 255 (give a colour table for "
                    "other values)",
                    "index not a class",
                )
            array = np.where(bad, IGNORE_INDEX, array)
        return array.astype(np.uint8)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        rgb = array[:, :, :3].astype(np.int64)
        keys = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
        if array.shape[2] == 3:
            return _lookup(keys, table.colours, path, "colour", report)
        painted = array[:, :, 3] != 0  # fully transparent = unpainted, whatever its RGB
        out = np.full(keys.shape, IGNORE_INDEX, dtype=np.uint8)
        out[painted] = _lookup(keys[painted], table.colours, path, "colour", report)
        return out
    raise FewshotError(path, f"unsupported mask mode {mode} (expected L, P, RGB or RGBA)")


def read_masks(
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    colours: str | os.PathLike[str] | None = None,
    report: ReadReport | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a folder of mask PNGs (or one PNG).

    Args:
        export: the folder or file.
        classes: label names -> class indices (for the colour table's names).
        colours: the colour table YAML; None uses the ontology's display colours.
        report: counts the masks read; a colour or index value in no table entry is an
            unknown element (see :class:`~label_tools.report.ReadReport`).

    Yields:
        (mask path relative to the folder, without suffix, (H, W) uint8 class indices).
    """
    table = (
        default_colour_table(classes) if colours is None else load_colour_table(colours, classes)
    )
    report = ReadReport() if report is None else report
    root, files = mask_files(export)
    for path in files:
        label = decode_mask(path, classes, table, report=report)
        report.read["mask PNG"] += 1
        yield path.relative_to(root).with_suffix("").as_posix(), label
