"""`fewshot demo` / `make demo`: the paper's same-day loop on the built-in synthetic world.

1. The world (:mod:`fewshot_seg.workflows.new_biome_world`): synthetic datasets of Mojave,
   Paso Robles and San Diego (the out-of-biome training data), and in Southern California
   chaparral, the new biome with both hazards (creeks, flooded ground, boulders, logs,
   fences), the drives of the day through the vehicle's forward camera: a survey drive (the
   frames to pick shots from), a held-out survey of other worlds (the test split, dense
   labels), a ``popup`` drive (a rock behind a bush that appears on approach, then a
   reverse) and a creek crossing.
2. Zero-shot: a Segmenter trained on the three biomes' sparse labels (``fewshot
   experiment``), scored on the held-out survey.
3. ``fewshot select`` picks 10 and 25 frames of the survey for the zero-shot model, with
   CVAT / LabelMe pre-annotations; the sparse labeller labels them (``fewshot synth
   frames-to-dataset``).
4. Few-shot: from the zero-shot encoder, runs with those picks added to the out-of-biome
   data, and beside them the same counts of random survey frames (the control); mIoU at the
   0.5 confidence rule on the held-out survey, beside a colour-only baseline
   (:mod:`fewshot_seg.evaluate.colour_baseline`) fitted on the same labels.
5. The popup drive and the creek crossing segmented by the few-shot model of the most
   picked shots (the same-day loop's product) itself and
   fused into voxel maps with range-based and Bayesian fusion (``fewshot map``), scored
   against the ground truth (``fewshot map-eval``); the popup drive also from the log's
   simulated segmenter (the fusion rules' own behaviour).

Everything goes under one folder with ``report.md`` (tables and pictures) and
``summary.json`` (the figures, docs/synth.md gives the schema). A folder that is not an
earlier demo's is never replaced.

The stages are :mod:`fewshot_seg.workflows.demo_steps`, the report
:mod:`fewshot_seg.workflows.demo_report`, the world and recipe
:mod:`fewshot_seg.workflows.demo_options` (re-exported here).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.core.devices import choose_threads
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.workflows.demo_options import (
    BIOMES,
    CHECKPOINT,
    NEW_BIOME,
    OUT_OF_BIOME,
    DemoOptions,
    recipe_overrides,
)
from fewshot_seg.workflows.demo_report import DemoReport, segmentation_markdown

__all__ = [
    "BIOMES",
    "CHECKPOINT",
    "NEW_BIOME",
    "OUT_OF_BIOME",
    "DemoOptions",
    "DemoReport",
    "Step",
    "recipe_overrides",
    "run_demo",
    "segmentation_markdown",
]

Step = Callable[[int, int, str], None]
"""Called as ``step(stage, stages, text)``: stage ``stage`` of ``stages`` is running."""


class _Progress:
    """The demo's stage counter: ``say(text)`` starts the next stage, ``advance=False`` news."""

    def __init__(self, step: Step | None, stages: int) -> None:
        self.step, self.stages, self.done = step, stages, 0

    def __call__(self, text: str, *, advance: bool = True) -> None:
        if advance:
            self.done += 1
        if self.step is not None:
            self.step(self.done, self.stages, text)


class _Clock:
    """Seconds per stage, for the report's "Time" section."""

    def __init__(self) -> None:
        self.started = self.since = time.perf_counter()
        self.timings: list[tuple[str, float]] = []

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.timings.append((name, now - self.since))
        self.since = now

    def total(self) -> list[tuple[str, float]]:
        return [*self.timings, ("total", time.perf_counter() - self.started)]


def _prepare_folder(out: Path) -> None:
    """Replace an earlier demo's folder; refuse any other non-empty folder."""
    if out.exists():
        if any(out.iterdir()) and not (out / "report.md").is_file():
            raise FewshotError(out, "exists and is not a demo folder (no report.md): not replaced")
        shutil.rmtree(out)
    out.mkdir(parents=True)


def run_demo(
    out: str | os.PathLike[str], options: DemoOptions = DemoOptions(), step: Step | None = None
) -> Path:
    """Run the demo pipeline into ``out`` and return the path of ``report.md``.

    Args:
        out: the demo's folder (``runs/demo`` from ``make demo``); an earlier demo's folder
            (one holding ``report.md``) is replaced, any other non-empty folder refused.
        options: sizes, recipe and seed.
        step: called as ``step(stage, stages, text)`` as each stage starts and with the
            training runs' news (a progress display).

    Raises:
        FewshotError: ``out`` is a non-empty folder that is not a demo's.
    """
    import torch

    from fewshot_seg.workflows import demo_report as section
    from fewshot_seg.workflows import demo_steps as stage

    out = Path(out)
    say = _Progress(step, stages=7)
    _prepare_folder(out)
    report, clock = DemoReport(), _Clock()
    threads_before = torch.get_num_threads()
    threads = choose_threads(options.threads)
    torch.set_num_threads(threads)

    world = stage.build_world(out, options, say)
    clock.lap("world: datasets and drives")
    runs = stage.train_zero_shot(out, options=options, world=world, say=say)
    clock.lap("zero-shot training")
    batches = stage.select_shots(out, options=options, world=world, runs=runs, say=say)
    clock.lap("frame selection and labelling")
    runs = stage.train_few_shot(
        out, options=options, world=world, runs=runs, batches=batches, say=say
    )
    clock.lap("few-shot training")
    say("fitting and evaluating the colour-only baseline on the same sparse labels")
    rows = runs.rows + stage.colour_baseline_rows(out, world, runs)
    clock.lap("colour baseline")
    largest = max(batches)
    composition = stage.sparse_composition(world, out / "labelled" / f"select_b{largest}")
    report.add("Datasets", section.datasets_section(options, composition, largest))
    report.add(
        "What to label: `fewshot select` on the survey drive",
        section.selection_section(batches[largest], runs.zero_shot, out, shots=largest),
    )
    report.add(
        "Segmentation: zero-shot vs few-shot (select and random picks) vs colour only",
        section.segmentation_section(options, rows, runs, out=out),
    )
    maps = stage.map_drives(out, options=options, world=world, runs=runs, say=say)
    clock.lap("mapping and map evaluation")
    report.add(
        "Semantic voxel map: range-based vs Bayesian fusion (`fewshot map`, `fewshot map-eval`)",
        section.map_section(options, maps, out),
    )

    timings = clock.total()
    torch.set_num_threads(threads_before)
    report.add("Time", section.time_section(threads, timings))
    summary = section.summary_json(
        options, composition, rows, maps=maps, timings=timings, threads=threads
    )
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    path = out / "report.md"
    atomic_write_text(path, report.markdown())
    return path
