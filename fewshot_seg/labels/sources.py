"""Finding the (image, label) pairs of a source dataset from the layout in its remap YAML.

A remap config's ``layout`` describes where a release keeps its files, so a new dataset is
added by writing YAML:

```yaml
layout:
  kind: paired_files                  # or dataset_folder: SRC is a dataset folder
  label_glob: "*/iid*/labels.png"     # label files, relative to SRC
  image: "{label_dir}/rgb.jpg"        # the image of a label (template, relative to SRC)
  id: "{parts[0]}_{parts[1]}"         # sample id (template)
  split_key: "{parts[0]}"             # optional: the value looked up in `splits`
  splits: {train: train, valid: test}
```

Template fields: ``stem`` (label file name without suffix), ``name`` (with suffix),
``parts`` (the label path's components relative to SRC) and ``label_dir`` (its folder
relative to SRC, ``.`` at the top).
"""

from __future__ import annotations

import os
import posixpath
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.dataset import plain_id

if TYPE_CHECKING:
    from fewshot_seg.formats.dataset import DatasetInfo

_LIST_SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SourcePair:
    """One sample of a source dataset.

    Attributes:
        id: the sample id in the output manifest.
        image: absolute path of the image.
        label: absolute path of the label file (None for an unlabelled sample).
        source_label: the label path relative to SRC (the manifest's ``source_label``).
        split: train / val / test or empty.
        biome, source: carried over from an input dataset folder; empty otherwise.
    """

    id: str
    image: Path
    label: Path | None
    source_label: str
    split: str = ""
    biome: str = ""
    source: str = ""


def _fields(rel_label: PurePosixPath) -> dict[str, Any]:
    parent = str(rel_label.parent)
    return {
        "stem": rel_label.stem,
        "name": rel_label.name,
        "parts": rel_label.parts,
        "label_dir": parent,
    }


def _render(template: str, fields: dict[str, Any], where: str) -> str:
    try:
        return template.format(**fields)
    except (KeyError, IndexError, ValueError, AttributeError) as exc:
        raise FewshotError(where, f"layout template {template!r} does not apply: {exc}") from None


def _pair_from_label(
    src: Path, rel_label: PurePosixPath, layout: dict[str, Any], where: str, image_rel: str | None
) -> SourcePair:
    fields = _fields(rel_label)
    if image_rel is None:
        image_rel = posixpath.normpath(_render(str(layout["image"]), fields, where))
    # Spaces and accents in a release's file names are common: the id is made plain, the
    # original name stays in source_label.
    sample_id = plain_id(_render(str(layout.get("id", "{stem}")), fields, where))
    split = ""
    if "split_key" in layout:
        key = _render(str(layout["split_key"]), fields, where)
        split = str(dict(layout.get("splits") or {}).get(key, ""))
    return SourcePair(
        id=sample_id,
        image=src / image_rel,
        label=src / rel_label,
        source_label=str(rel_label),
        split=split,
    )


def _read_list(src: Path, list_file: Path) -> list[tuple[str, str]]:
    """The (image, label) lines of a release split list, paths relative to SRC."""
    try:
        lines = list_file.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise FewshotError(list_file, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FewshotError(list_file, f"cannot read: {exc}") from None
    pairs = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 2:
            raise FewshotError(list_file, f"line {number}: expected '<image> <label>'")
        pairs.append((fields[0], fields[1]))
    return pairs


def find_pairs(
    layout: dict[str, Any],
    src: str | os.PathLike[str],
    *,
    where: str = "layout",
    list_file: str | os.PathLike[str] | None = None,
) -> list[SourcePair]:
    """All samples of a ``paired_files`` source, sorted by label path.

    Args:
        layout: the remap config's ``layout`` mapping.
        src: the source root.
        where: the config file, named in errors about the layout.
        list_file: optional release split list (``<image> <label>`` per line, relative to
            SRC); the split is taken from its file name when that names one.

    Raises:
        FewshotError: nothing found, a listed or derived image missing, duplicate ids.
    """
    src = Path(src)
    if not src.is_dir():
        raise FewshotError(src, "no such folder")
    if list_file is not None:
        list_file = Path(list_file)
        list_split = next((s for s in _LIST_SPLITS if s in list_file.stem.lower()), "")
        pairs = []
        for image_rel, label_rel in _read_list(src, list_file):
            pair = _pair_from_label(src, PurePosixPath(label_rel), layout, where, image_rel)
            pairs.append(SourcePair(pair.id, pair.image, pair.label, pair.source_label, list_split))
        if not pairs:
            raise FewshotError(list_file, "the list names no samples")
    else:
        if "label_glob" not in layout or "image" not in layout:
            raise FewshotError(where, "a paired_files layout needs 'label_glob' and 'image'")
        labels = sorted(src.glob(str(layout["label_glob"])))
        pairs = [
            _pair_from_label(src, PurePosixPath(p.relative_to(src).as_posix()), layout, where, None)
            for p in labels
            if p.is_file()
        ]
        if not pairs:
            raise FewshotError(src, f"empty source: no label files match {layout['label_glob']!r}")
    seen: dict[str, str] = {}
    for pair in pairs:
        if pair.id in seen:
            raise FewshotError(
                src, f"two samples get id {pair.id}: {seen[pair.id]} and {pair.source_label}"
            )
        seen[pair.id] = pair.source_label
        if not pair.image.is_file():
            raise FewshotError(pair.image, f"no such image for label {pair.source_label}")
        if list_file is not None and pair.label is not None and not pair.label.is_file():
            raise FewshotError(pair.label, "no such label file")  # globbed ones exist
    return pairs


def pairs_from_dataset(
    src: str | os.PathLike[str], ontology_name: str
) -> tuple[list[SourcePair], DatasetInfo]:
    """The samples of a dataset folder in ontology ``ontology_name`` and its ``dataset.yaml``.

    The folder is ``dataset_folder``; the output inherits the biome, source and licence of its
    ``dataset.yaml``.
    """
    from fewshot_seg.formats.dataset import read_dataset

    dataset = read_dataset(src)
    if dataset.info.ontology != ontology_name:
        raise FewshotError(
            Path(src) / "dataset.yaml",
            f"ontology is {dataset.info.ontology}, this remap reads {ontology_name}",
        )
    if len(dataset) == 0:
        raise FewshotError(Path(src) / "manifest.csv", "empty source: no samples")
    pairs = [
        SourcePair(
            id=s.id,
            image=s.image,
            label=s.label,
            source_label=str(s.label.relative_to(dataset.root).as_posix()) if s.label else "",
            split=s.split,
            biome=s.biome,
            source=s.source or dataset.info.source,
        )
        for s in dataset.samples()
    ]
    return pairs, dataset.info
