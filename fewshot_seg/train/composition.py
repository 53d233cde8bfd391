"""Few-shot training compositions as the paper runs them (``docs/training.md``).

Out-of-biome datasets contribute their ``train`` split (all labelled samples when a dataset
has no split column values) and their ``val`` split; an in-biome dataset contributes N
samples drawn with a seed from its training pool, split 80/20 into train / val. When an
in-biome set is given, validation uses only its share (the paper selects by in-biome val).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.composition import Composition, Item
from fewshot_seg.formats.dataset import Dataset, Sample, read_dataset


def _labelled(dataset: Dataset, split: str | None) -> list[Sample]:
    return [s for s in dataset.samples(split) if s.label is not None]


def _training_pool(dataset: Dataset) -> list[Sample]:
    has_splits = (dataset.manifest["split"] != "").any()
    return _labelled(dataset, "train") if has_splits else _labelled(dataset, None)


def _check_ontology(reference: Ontology | None, dataset: Dataset) -> Ontology:
    if reference is None:
        return dataset.ontology
    if tuple(reference.classes) != tuple(dataset.ontology.classes):
        raise FewshotError(
            dataset.root / "dataset.yaml",
            f"ontology {dataset.ontology.name} ({', '.join(dataset.ontology.classes)}) differs "
            f"from {reference.name} ({', '.join(reference.classes)}) of the other datasets",
        )
    return reference


def compose(
    datasets: list[str | os.PathLike[str]],
    in_biome: str | os.PathLike[str] | None = None,
    *,
    shots: int | None = None,
    seed: int = 0,
    val_fraction: float = 0.2,
) -> Composition:
    """Build a composition.

    Args:
        datasets: out-of-biome dataset folders (``--data``), possibly empty when ``in_biome``
            is given.
        in_biome: the in-biome dataset folder (``--in-biome``).
        shots: N in-biome samples (the paper uses 10, 25, 50); required with ``in_biome``.
        seed: seeds the draw of the N samples and their train / val split.
        val_fraction: share of the N samples used for validation (0.2: 80/20).

    Raises:
        FewshotError: no data, datasets of different ontologies, too few in-biome samples,
            an empty training set.
    """
    if not datasets and in_biome is None:
        raise FewshotError("--data", "no training data: give --data DATASET or --in-biome")
    if (in_biome is None) != (shots is None):
        raise FewshotError("--shots", "--in-biome and --shots go together")
    ontology: Ontology | None = None
    items: list[Item] = []
    for folder in datasets:
        dataset = read_dataset(folder)
        ontology = _check_ontology(ontology, dataset)
        name = str(Path(folder))
        items += [Item("train", "out_of_biome", name, s) for s in _training_pool(dataset)]
        if in_biome is None:
            items += [Item("val", "out_of_biome", name, s) for s in _labelled(dataset, "val")]
    if in_biome is not None:
        assert shots is not None  # --shots goes with --in-biome (checked above)
        dataset = read_dataset(in_biome)
        ontology = _check_ontology(ontology, dataset)
        pool = _training_pool(dataset)
        if shots < 1 or shots > len(pool):
            raise FewshotError(
                in_biome, f"--shots {shots}: the dataset has {len(pool)} labelled training samples"
            )
        order = np.random.default_rng(seed).permutation(len(pool))[:shots]
        n_val = int(round(val_fraction * shots))
        if shots > 1:
            n_val = min(max(n_val, 1 if val_fraction > 0 else 0), shots - 1)
        name = str(Path(in_biome))
        for rank, index in enumerate(order):
            role = "val" if rank < n_val else "train"
            items.append(Item(role, "in_biome", name, pool[int(index)]))
    assert ontology is not None
    composition = Composition(ontology=ontology, items=items)
    if not composition.of_role("train"):
        where = datasets[0] if datasets else in_biome
        assert where is not None  # no --data means --in-biome was given (checked above)
        raise FewshotError(where, "no labelled training samples")
    return composition
