"""`fewshot stats`: the paper's dataset-composition table.

Rows per biome (or source, or split) and a total: number of images, share of all pixels
that are labelled, and the share of the labelled pixels in each class, in percent.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX
from fewshot_seg.core.parallel import parallel_map
from fewshot_seg.formats.dataset import (
    Dataset,
    check_label_fits_image,
    check_label_values,
    read_dataset,
)
from fewshot_seg.formats.images import image_size, read_label

GROUPINGS = ("biome", "source", "split")


def _count_one(job: tuple[str, str, int]) -> np.ndarray:
    path, image, num_classes = job
    label = read_label(path)
    if label.dtype != np.uint8:
        raise FewshotError(path, "label PNG must be 8-bit")
    check_label_values(label, num_classes, path)
    # The image's header is enough to check its size, as train and eval do with the pixels.
    width, height = image_size(image)
    check_label_fits_image(label, (height, width), path)
    counts = np.bincount(label.ravel(), minlength=256)
    return np.concatenate([[label.size], counts[:num_classes]])


def label_counts(dataset: Dataset, workers: int = 0) -> pd.DataFrame:
    """Pixel counts of every labelled sample of a dataset.

    Returns:
        One row per sample with the manifest columns ``id, biome, source, split``, then
        ``pixels`` (H*W) and one int64 column per class of the ontology (labelled pixels of
        that class). Unlabelled pixels are ``pixels`` minus the class columns.
    """
    samples = [s for s in dataset.samples() if s.label is not None]
    jobs = [(str(s.label), str(s.image), dataset.ontology.num_classes) for s in samples]
    rows = list(parallel_map(_count_one, jobs, workers=workers if len(jobs) > 8 else 1))
    columns = ["pixels", *dataset.ontology.classes]
    counts = np.asarray(rows, dtype=np.int64).reshape(len(rows), len(columns))
    frame = pd.DataFrame(counts, columns=columns)
    meta = pd.DataFrame(
        {
            "id": [s.id for s in samples],
            "biome": [s.biome for s in samples],
            "source": [s.source or dataset.info.source for s in samples],
            "split": [s.split for s in samples],
        }
    )
    return pd.concat([meta, frame], axis=1)


def composition_table(
    counts: pd.DataFrame, classes: Sequence[str], by: str = "biome"
) -> pd.DataFrame:
    """The composition table from :func:`label_counts` rows.

    Args:
        counts: rows of :func:`label_counts` (of one or several datasets of one ontology).
        classes: the ontology's class names, in order.
        by: the grouping column: ``biome``, ``source`` or ``split``.

    Returns:
        One row per group (sorted) plus ``Total``: ``images``, ``labelled_pct`` (labelled
        share of all pixels) and ``<class>_pct`` (share of the labelled pixels), percent.
    """
    if by not in GROUPINGS:
        raise FewshotError("--by", f"must be one of {', '.join(GROUPINGS)}, got {by!r}")
    classes = list(classes)
    grouped = counts.assign(**{by: counts[by].replace("", "(none)")}).groupby(by, sort=True)
    sums = grouped[["pixels", *classes]].sum()
    sums["images"] = grouped.size()
    total = sums.sum(axis=0).to_frame("Total").T
    table = pd.concat([sums, total])
    labelled = table[classes].sum(axis=1)
    result = pd.DataFrame(index=table.index)
    result.index.name = by
    result["images"] = table["images"].astype(np.int64)
    result["labelled_pct"] = 100.0 * labelled / table["pixels"]
    safe = labelled.where(labelled > 0, np.nan)
    for name in classes:
        result[f"{name}_pct"] = 100.0 * table[name] / safe
    return result


def dataset_stats(
    paths: Sequence[str | os.PathLike[str]], by: str = "biome", workers: int = 0
) -> pd.DataFrame:
    """The composition table of one or several dataset folders (one ontology)."""
    if not paths:
        raise FewshotError("stats", "no dataset given")
    datasets = [read_dataset(p) for p in paths]
    first = datasets[0].ontology
    for d in datasets[1:]:
        if d.ontology.classes != first.classes:
            raise FewshotError(
                d.root / "dataset.yaml",
                f"ontology {d.info.ontology} differs from {datasets[0].info.ontology}",
            )
    counts = pd.concat([label_counts(d, workers) for d in datasets], ignore_index=True)
    if counts.empty:
        raise FewshotError(datasets[0].root, "no labelled samples")
    return composition_table(counts, first.classes, by=by)


def to_markdown(table: pd.DataFrame, digits: int = 1) -> str:
    """A GitHub-flavoured Markdown table (percentages rounded to ``digits``)."""
    headers = [str(table.index.name or ""), *map(str, table.columns)]
    lines = [
        "| " + " | ".join(headers) + " |",
        "|" + "|".join(["---"] + ["---:"] * len(table.columns)) + "|",
    ]
    for name, *values in table.itertuples():
        cells = [str(name)]
        for value in values:
            if isinstance(value, int | np.integer):
                cells.append(str(int(value)))
            elif pd.isna(value):
                cells.append("–")
            else:
                cells.append(f"{float(value):.{digits}f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def short_names(names: Sequence[str], width: int = 5) -> list[str]:
    """Column headers of at most ``width`` characters for a terminal, unique, in order.

    A name that fits is kept; ``lush_vegetation`` becomes ``l.veg``, ``obstacle`` ``obst.``.
    A clash falls back to the name's first letters and its position (``gr2``).
    """
    out: list[str] = []
    for position, name in enumerate(names):
        words = [w for w in name.replace("-", "_").split("_") if w]
        if len(name) <= width:
            short = name
        elif len(words) > 1:
            short = f"{words[0][0]}.{words[-1][: width - 2]}"
        else:
            short = name[: width - 1] + "."
        if short in out:
            short = f"{name[: width - len(str(position))]}{position}"
        out.append(short)
    return out


def write_table(table: pd.DataFrame, path: str | os.PathLike[str]) -> None:
    """Write the table atomically as Markdown (``.md``) or CSV (``.csv``)."""
    from fewshot_seg.core.atomic import atomic_write_text

    path = Path(path)
    if path.suffix == ".md":
        atomic_write_text(path, to_markdown(table))
    elif path.suffix == ".csv":
        atomic_write_text(path, table.to_csv(float_format="%.4f"))
    else:
        raise FewshotError(path, "--out must end in .md or .csv")


__all__ = [
    "GROUPINGS",
    "IGNORE_INDEX",
    "composition_table",
    "dataset_stats",
    "label_counts",
    "to_markdown",
    "write_table",
]
