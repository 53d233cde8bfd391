"""The run folder of ``fewshot train`` and the training state that makes ``--resume`` exact.

```
RUN/
  config.yaml              # the resolved config (a valid config itself)
  composition.csv          # the samples trained / validated on
  class_weights.json       # method, weight and labelled-pixel count per class
  metrics.csv              # one row per epoch
  checkpoints/
    last.safetensors/.yaml # the latest weights (a loadable checkpoint)
    best.safetensors/.yaml # the best by validation mIoU
    state.pt               # weights, optimizer, scheduler position, RNG states, epoch
  tensorboard/             # event files, when tensorboard is installed
```

Every file is written atomically. ``state.pt`` is written last at the end of an epoch: it is
the commit point a resumed run starts from, and rows of ``metrics.csv`` after its epoch
are dropped on resume, so a run killed at any moment resumes without duplicate rows.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pandas as pd
import torch
import yaml

from fewshot_seg.atomic import atomic_path, atomic_write_text
from fewshot_seg.data.dataset import Sample
from fewshot_seg.errors import FewshotError
from fewshot_seg.ontology import Ontology
from fewshot_seg.train.composition import COMPOSITION_COLUMNS, Composition, Item


class RunFolder:
    """Paths and writers of one run folder."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.checkpoints = self.root / "checkpoints"

    config = property(lambda self: self.root / "config.yaml")
    composition = property(lambda self: self.root / "composition.csv")
    class_weights = property(lambda self: self.root / "class_weights.json")
    metrics = property(lambda self: self.root / "metrics.csv")
    last = property(lambda self: self.checkpoints / "last.safetensors")
    best = property(lambda self: self.checkpoints / "best.safetensors")
    state = property(lambda self: self.checkpoints / "state.pt")
    tensorboard = property(lambda self: self.root / "tensorboard")

    def create(self) -> None:
        """Make the folder for a new run; an existing non-empty one is an error."""
        if self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir())):
            raise FewshotError(self.root, "already exists (use --resume to continue that run)")
        self.checkpoints.mkdir(parents=True, exist_ok=True)

    def write_config(self, document: dict[str, Any]) -> None:
        atomic_write_text(self.config, yaml.safe_dump(document, sort_keys=False))

    def write_metrics(self, rows: list[dict[str, Any]], columns: list[str]) -> None:
        buffer = io.StringIO()
        pd.DataFrame(rows, columns=columns).to_csv(buffer, index=False, float_format="%.6g")
        atomic_write_text(self.metrics, buffer.getvalue())

    def read_metrics(self, up_to_epoch: int) -> list[dict[str, Any]]:
        """Rows of ``metrics.csv`` with epoch <= ``up_to_epoch`` (the committed ones)."""
        if not self.metrics.is_file():
            return []
        frame = pd.read_csv(self.metrics, keep_default_na=False)
        frame = frame[frame["epoch"] <= up_to_epoch]
        return frame.to_dict("records")

    def save_state(self, state: dict[str, Any]) -> None:
        with atomic_path(self.state) as tmp:
            torch.save(state, tmp)

    def load_state(self) -> dict[str, Any]:
        if not self.state.is_file():
            raise FewshotError(self.state, "nothing to resume: no training state in this run")
        try:
            return torch.load(self.state, map_location="cpu", weights_only=True)
        except Exception as exc:  # a corrupt state file, whatever the unpickler says
            raise FewshotError(self.state, f"unreadable training state: {exc}") from None

    def read_composition(self, ontology: Ontology) -> Composition:
        """The composition of an earlier run (for ``--resume``)."""
        if not self.composition.is_file():
            raise FewshotError(self.composition, "no such file")
        frame = pd.read_csv(self.composition, dtype=str, keep_default_na=False)
        missing = [c for c in COMPOSITION_COLUMNS if c not in frame.columns]
        if missing:
            raise FewshotError(self.composition, f"missing columns: {', '.join(missing)}")
        items = [
            Item(
                role=r.role,
                origin=r.origin,
                dataset=r.dataset,
                sample=Sample(
                    id=r.id,
                    image=Path(r.image),
                    label=Path(r.label),
                    biome=r.biome,
                    source="",
                    split="",
                    source_label="",
                ),
            )
            for r in frame.itertuples(index=False)
        ]
        return Composition(ontology=ontology, items=items)
