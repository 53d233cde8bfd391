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
  train.lock               # pid and host of the process training it (locked while it runs)
```

The folder is created whole (config, composition, class weights, ``checkpoints/``, the lock)
in a temporary sibling and renamed into place, after the data has been checked: a failed
start leaves no folder. Every file is written atomically. ``state.pt`` is written last at
the end of an epoch, or mid-epoch when a signal stops the run: it is the commit point a
resumed run starts from, and rows of ``metrics.csv`` after its epoch are dropped on resume,
so a run killed at any moment resumes without duplicate rows.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

import pandas as pd
import torch
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_path, atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.locks import lock_holder, try_lock
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.composition import COMPOSITION_COLUMNS, Composition, Item
from fewshot_seg.formats.dataset import Sample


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

    lock = property(lambda self: self.root / "train.lock")

    def checkpoint(self, which: str, *, fallback: bool = False) -> Path:
        """``checkpoints/<which>.safetensors`` (``which``: ``best`` or ``last``).

        With ``fallback``, ``best`` of a run that has none (no validation set) is ``last``.
        """
        if which not in ("best", "last"):
            raise ValueError(f"a run keeps its best and last checkpoints, not {which!r}")
        chosen = self.checkpoints / f"{which}.safetensors"
        if fallback and which == "best" and not chosen.is_file():
            return self.checkpoints / "last.safetensors"
        return chosen

    def check_new(self, *, overwrite: bool) -> None:
        """Refuse to start a new run over an existing one, unless ``overwrite``.

        Even with ``overwrite``, a run another live process trains is refused.
        """
        if not self.root.exists():
            return
        if not self.root.is_dir():
            raise FewshotError(self.root, "is a file")
        if not any(self.root.iterdir()):
            return
        if not overwrite:
            raise FewshotError(
                self.root,
                "already exists (use --resume to continue that run, --overwrite to replace it)",
            )
        # Probe the old run's lock: a live trainer holds it.
        with self.locked():
            pass

    @contextlib.contextmanager
    def create(self, files: dict[str, str], *, overwrite: bool = False) -> Iterator[None]:
        """Create the run folder whole and hold its lock while the caller trains.

        Args:
            files: file name -> text of the files a new run starts with (``config.yaml``,
                ``composition.csv``, ``class_weights.json``).
            overwrite: replace an existing run (refused while another process trains it).
        """
        self.check_new(overwrite=overwrite)
        replace = self.root.exists()
        with contextlib.ExitStack() as stack:
            if replace:  # keep the old run locked until the new one has replaced it
                stack.enter_context(self.locked())
            with atomic_directory(self.root, overwrite=replace) as tmp:
                for name, text in files.items():
                    (tmp / name).write_text(text, encoding="utf-8")
                (tmp / "checkpoints").mkdir()
                handle = _lock_file(tmp / self.lock.name, self.root)
            stack.close()
            try:
                yield
            finally:
                handle.close()

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold ``train.lock``, an exclusive ``flock``.

        The kernel drops it when the process dies, even by SIGKILL, so a killed run never leaves
        a stale lock.
        """
        handle = _lock_file(self.lock, self.root)
        try:
            yield
        finally:
            handle.close()

    def write_config(self, document: dict[str, Any]) -> None:
        """Write the run's resolved ``config.yaml`` (atomically)."""
        atomic_write_text(self.config, yaml.safe_dump(document, sort_keys=False))

    def write_metrics(self, rows: list[dict[str, Any]], columns: list[str]) -> None:
        """Write ``metrics.csv``: one row per evaluation, these columns (atomically)."""
        buffer = io.StringIO()
        pd.DataFrame(rows, columns=columns).to_csv(buffer, index=False, float_format="%.6g")
        atomic_write_text(self.metrics, buffer.getvalue())

    def read_metrics(self, up_to_epoch: int) -> list[dict[str, Any]]:
        """Rows of ``metrics.csv`` with epoch <= ``up_to_epoch`` (the committed ones)."""
        if not self.metrics.is_file():
            return []
        frame = pd.read_csv(self.metrics, keep_default_na=False)
        frame = frame[frame["epoch"] <= up_to_epoch]
        rows: list[dict[str, Any]] = frame.to_dict("records")
        return rows

    def save_state(self, state: dict[str, Any]) -> None:
        """Write the training state that ``--resume`` continues from (atomically)."""
        with atomic_path(self.state) as tmp:
            torch.save(state, tmp)

    def load_state(self) -> dict[str, Any]:
        """Read back the training state :meth:`save_state` wrote.

        Raises:
            FewshotError: the run holds no training state.
        """
        if not self.state.is_file():
            raise FewshotError(self.state, "nothing to resume: no training state in this run")
        try:
            # The pickle boundary: weights_only=True allows only tensors and plain containers.
            state: dict[str, Any] = torch.load(self.state, map_location="cpu", weights_only=True)
            return state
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
                role=r["role"],
                origin=r["origin"],
                dataset=r["dataset"],
                sample=Sample(
                    id=r["id"],
                    image=Path(r["image"]),
                    label=Path(r["label"]),
                    biome=r["biome"],
                    source="",
                    split="",
                    source_label="",
                ),
            )
            for r in frame.to_dict("records")  # every value a str (dtype=str)
        ]
        return Composition(ontology=ontology, items=items)


def _lock_file(path: Path, run: Path) -> TextIO:
    """Hold the lock of ``path`` (:func:`fewshot_seg.core.locks.try_lock`) or refuse the run."""
    handle = try_lock(path)
    if handle is None:
        raise FewshotError(run, f"is being trained by another process ({lock_holder(path)})")
    return handle
