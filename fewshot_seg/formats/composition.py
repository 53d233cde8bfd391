"""``composition.csv``: the samples a training run trains and validates on (docs/formats.md).

One row per sample: role (train | val), origin (out_of_biome | in_biome), dataset folder,
sample id, image and label paths, biome. Written by :func:`fewshot_seg.train.compose`'s
caller into the run folder and read back on resume (:mod:`fewshot_seg.formats.run_folder`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import pandas as pd

from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.dataset import Sample

COMPOSITION_COLUMNS = ["role", "origin", "dataset", "id", "image", "label", "biome"]


@dataclass(frozen=True)
class Item:
    """One training or validation sample of a composition."""

    role: str  # train | val
    origin: str  # out_of_biome | in_biome
    dataset: str  # dataset folder
    sample: Sample


@dataclass
class Composition:
    """The samples a run trains and validates on, and their common ontology."""

    ontology: Ontology
    items: list[Item]

    def of_role(self, role: str) -> list[Item]:
        """The items of one role (``train``, ``test``, ...), in file order."""
        return [item for item in self.items if item.role == role]

    def to_csv(self) -> str:
        """``composition.csv``: one row per sample (role, origin, dataset, id, paths, biome)."""
        rows = [
            {
                "role": it.role,
                "origin": it.origin,
                "dataset": it.dataset,
                "id": it.sample.id,
                "image": str(it.sample.image),
                "label": str(it.sample.label),
                "biome": it.sample.biome,
            }
            for it in self.items
        ]
        buffer = io.StringIO()
        pd.DataFrame(rows, columns=COMPOSITION_COLUMNS).to_csv(buffer, index=False)
        return buffer.getvalue()
