"""The world of the same-day loop, built once for the demo and the label-efficiency experiment.

Out-of-biome training data and, in the new biome, the drives of the day, all through the
vehicle's own forward camera (``fewshot synth log``'s default pitch):

- ``datasets/<biome>``: ``fewshot synth dataset`` of each out-of-biome biome (its ``sparse6``
  labels train the zero-shot model);
- ``logs/survey``: a survey drive with camera labels (two pop-up rocks, a reverse each, an
  intervention, a plain drive; ``fewshot synth log --scenario survey --labels``): the frames
  `fewshot select` picks the shots from, worlds of their own;
- ``logs/test_drive``: a survey of other worlds (the held-out test split, every frame, dense
  labels);
- ``logs/popup``, ``logs/water``: the drives the learned model maps (a rock behind a bush
  and a reverse; a creek across the trail), on worlds of their own again;
- ``survey_frames``: every survey frame labelled sparsely (the random control's pool) and
  ``test``: every held-out frame, dense (``fewshot synth frames-to-dataset``).

World seeds: the datasets ``seed + i``, the popup and water drives ``seed``, the survey's
segments CRCs of ``survey/<seed>/<i>`` and the held-out survey's of ``survey/<seed+1>/<i>``
(:mod:`fewshot_seg.synth.survey`), so no drive shares a world with another.

The pieces are independent, so they are rendered by a pool of processes (each one writes
its own folder atomically); a piece whose folder exists is kept, so a stopped build goes on
where it stopped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fewshot_seg.labels.sparsify import SparsifyOptions
from fewshot_seg.synth.log import LogOptions

Step = Callable[[str], None]

#: The drives of the new biome, and what each is for.
DRIVES = {
    "survey": "the survey drive to pick shots from (fewshot synth log --scenario survey --labels)",
    "test_drive": "the held-out survey of other worlds (the test split)",
    "popup": "the popup drive (a rock behind a bush, then a reverse)",
    "water": "the creek crossing",
}


@dataclass(frozen=True)
class WorldSpec:
    """What to build.

    Attributes:
        out_of_biome: the training biomes.
        new_biome: the biome of the day's drives.
        images: images per out-of-biome dataset.
        size: (width, height) of the images and the drives' camera.
        seed: the world seed (see the module docstring).
        drive: the drives' sensor options (``labels`` is set per drive).
        drives: which of :data:`DRIVES` to build (the survey and the held-out survey always).
        sparsify: the labeller's rules for the survey frames.
    """

    out_of_biome: tuple[str, ...]
    new_biome: str
    images: int
    size: tuple[int, int]
    seed: int
    drive: LogOptions
    drives: tuple[str, ...] = ("survey", "test_drive", "popup", "water")
    sparsify: SparsifyOptions = SparsifyOptions()


@dataclass(frozen=True)
class _Piece:
    """One independent piece of the world: a dataset or a drive, into ``folder``."""

    kind: str  # "dataset" or a key of DRIVES
    biome: str
    seed: int
    folder: Path
    size: tuple[int, int]
    images: int
    drive: LogOptions


def _build_piece(piece: _Piece) -> str:
    """Render one piece (a pool worker's job); returns its folder's name."""
    from fewshot_seg.synth.dataset import DatasetOptions, write_synth_dataset
    from fewshot_seg.synth.log import write_synth_log
    from fewshot_seg.synth.survey import write_survey_log

    if piece.kind == "dataset":
        # workers=1: a pool worker may not start a pool of its own.
        options = DatasetOptions(size=piece.size, workers=1)
        write_synth_dataset(
            piece.folder, biome=piece.biome, images=piece.images, seed=piece.seed, options=options
        )
    elif piece.kind in ("survey", "test_drive"):
        labelled = dataclasses.replace(piece.drive, labels=True)
        write_survey_log(
            piece.folder,
            seen_biome=piece.biome,
            novel_biome=None,
            seed=piece.seed,
            options=labelled,
        )
    else:
        scenario = {"popup": "popup", "water": "water"}[piece.kind]
        write_synth_log(
            piece.folder, scenario=scenario, biome=piece.biome, seed=piece.seed, options=piece.drive
        )
    return piece.folder.name


def _pieces(spec: WorldSpec, root: Path) -> list[_Piece]:
    drive = dataclasses.replace(spec.drive, size=spec.size, labels=False)
    seeds = {"survey": spec.seed, "test_drive": spec.seed + 1, "popup": spec.seed,
             "water": spec.seed}  # fmt: skip
    pieces = [
        _Piece(kind, spec.new_biome, seeds[kind], root / "logs" / kind, spec.size, 0, drive)
        for kind in DRIVES
        if kind in (*spec.drives, "survey", "test_drive")
    ]
    # The surveys first: they are the longest, and a pool keeps both cores busy after them.
    pieces += [
        _Piece(
            "dataset",
            biome,
            spec.seed + i,
            root / "datasets" / biome,
            spec.size,
            spec.images,
            drive,
        )  # fmt: skip
        for i, biome in enumerate(spec.out_of_biome)
    ]
    return pieces


def build_world(spec: WorldSpec, root: Path, *, step: Step, workers: int = 0) -> dict[str, Path]:
    """Build every missing piece under ``root`` and return where each one is.

    Args:
        spec: what to build.
        root: the world's folder.
        step: called with a line of text per stage.
        workers: processes rendering pieces at once (0 = every core; 1 = here, in turn).

    Returns:
        ``{"datasets/<biome>": the biome's sparse6 folder, "<drive>": its log folder,
        "survey_frames": ..., "test": ...}``.
    """
    from fewshot_seg.core.parallel import parallel_map
    from fewshot_seg.synth.labeller import frames_to_dataset

    pieces = _pieces(spec, root)
    todo = [p for p in pieces if not p.folder.exists()]
    if todo:
        names = ", ".join(f"{p.biome} {p.kind}" if p.kind == "dataset" else p.kind for p in todo)
        step(f"world: rendering {names}")
        for _ in parallel_map(_build_piece, todo, workers=workers):
            pass
    rules = dataclasses.replace(spec.sparsify, workers=workers)
    logs = {p.kind: p.folder for p in pieces if p.kind != "dataset"}
    if not (root / "survey_frames").exists():
        step("world: labelling every survey frame sparsely (the random control's pool)")
        frames_to_dataset(logs["survey"], root / "survey_frames", sparsify=rules)
    if not (root / "test").exists():
        step("world: the held-out survey's frames, densely labelled (the test split)")
        frames_to_dataset(logs["test_drive"], root / "test", dense=True, split="test",
                          sparsify=rules)  # fmt: skip
    return {
        **{f"datasets/{b}": root / "datasets" / b / "sparse6" for b in spec.out_of_biome},
        **logs,
        "survey_frames": root / "survey_frames",
        "test": root / "test",
    }
