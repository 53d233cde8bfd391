"""The stages of ``fewshot demo``, one function each, in the order the demo runs them.

Each stage writes into the demo folder what the command it stands for would write
(``fewshot synth dataset`` / ``synth log``, ``fewshot experiment``, ``fewshot select``,
``fewshot synth frames-to-dataset``, ``fewshot map``, ``fewshot map-eval``) and returns what
the report needs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.formats.eval_report import read_eval_metrics
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.workflows.demo_options import (
    CHECKPOINT,
    NEW_BIOME,
    OUT_OF_BIOME,
    DemoOptions,
    recipe_overrides,
)
from fewshot_seg.workflows.demo_report import iou_row

Say = Callable[..., None]
"""Called as ``say(text)`` as a stage starts, ``say(text, advance=False)`` with its news."""

#: How the few-shot rows' shots were chosen: by ``fewshot select`` or at random (the
#: control), both from the frames of the same survey drive.
PICKS = ("select", "random")


def build_world(out: Path, options: DemoOptions, say: Say) -> dict[str, Path]:
    """The out-of-biome datasets and the new biome's drives, forward camera.

    :func:`fewshot_seg.workflows.new_biome_world.build_world` into ``out/world``: the world of
    the label-efficiency experiment, with the creek crossing added.
    """
    from fewshot_seg.workflows.new_biome_world import WorldSpec
    from fewshot_seg.workflows.new_biome_world import build_world as build

    say("rendering the out-of-biome datasets and the drives of the new biome")
    spec = WorldSpec(
        out_of_biome=OUT_OF_BIOME,
        new_biome=NEW_BIOME,
        images=options.images,
        size=options.size,
        seed=options.seed,
        drive=options.drive_options(),
    )
    # ``--jobs`` processes render the pieces as they train the runs (0 = one per core): 1
    # keeps the demo in this process.
    return build(
        spec, out / "world", step=lambda text: say(text, advance=False), workers=options.jobs
    )


def _grid(
    options: DemoOptions,
    world: dict[str, Path],
    settings: list[dict],
    datasets: dict[str, Path],
    epochs: int,
    pretrained: Path | None,
    checkpoint: str,
) -> dict:
    """One ``fewshot experiment`` grid of the demo: the demo's recipe, tested on the survey."""
    return {
        "name": "demo",
        "train": "demo_cpu",
        "set": recipe_overrides(options, epochs, pretrained),
        "datasets": {
            **{f"{b}_sparse": str(world[f"datasets/{b}"]) for b in OUT_OF_BIOME},
            "test": str(world["test"]),
            **{name: str(path) for name, path in datasets.items()},
        },
        "settings": [
            {"out_of_biome": [f"{b}_sparse" for b in OUT_OF_BIOME], "test": "test", **s}
            for s in settings
        ],
        "seeds": [options.seed],
        "checkpoint": checkpoint,
        "eval": {
            "threshold": 0.5,
            "split": "test",
            "mode": "whole",
            "samples": 4,
            "refine": options.refine,
        },
        "caption": (
            "Segmenter (configs/train/demo_cpu.yaml) trained from scratch on this CPU on "
            "synthetic biomes (no pretrained weights are downloaded); the few-shot runs start "
            "from the zero-shot run's encoder. mIoU (%) at the paper's 0.5 confidence rule on "
            f"a held-out survey of other {NEW_BIOME} worlds (dense labels)."
        ),
    }


def _run_grid(out: Path, name: str, document: dict, say: Say, jobs: int = 1) -> Path:
    """Run one grid of the demo (``fewshot experiment``), ``jobs`` runs at a time."""
    from fewshot_seg.workflows.experiment import load_experiment, run_experiment
    from fewshot_seg.workflows.launch import LaunchOptions

    config = out / f"{name}.yaml"
    atomic_write_text(config, yaml.safe_dump(document, sort_keys=False))
    run_experiment(
        load_experiment(config),
        out / "experiment" / name,
        step=lambda t: say(t, advance=False),
        launch=LaunchOptions(jobs=jobs),
    )
    return out / "experiment" / name / "runs"


def _metrics(run: Path) -> dict[str, Any]:
    return read_eval_metrics(run / "eval")


@dataclass
class Runs:
    """The demo's training runs and their rows of the segmentation table.

    Attributes:
        zero_shot: the zero-shot run (out-of-biome data only).
        few_shot: ``(picks, shots)`` -> run folder, picks in :data:`PICKS`.
        rows: the segmenter's rows of the segmentation table (summary.json's schema).
    """

    zero_shot: Path
    few_shot: dict[tuple[str, int], Path] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)

    def map_model(self) -> tuple[str, int]:
        """The run whose model maps the drives (its key): the most shots `fewshot select` picked.

        It is the same-day loop's product (the frames select picked, labelled, trained on)
        and the model the segmentation thresholds are stated for; the random runs are the
        control. Not the run with the highest held-out mIoU: that chose a model by the test
        split the demo reports, and between the 10- and 25-shot models by differences of
        0.1-0.3 points, which on seed 2 decided whether the map marked the rock at all
        (docs/results/demo_seeds.md).
        """
        return max(key for key in self.few_shot if key[0] == "select")


def train_zero_shot(out: Path, *, options: DemoOptions, world: dict[str, Path], say: Say) -> Runs:
    """The zero-shot model: the out-of-biome datasets only, scored on the held-out survey."""
    say(f"training the zero-shot Segmenter on {', '.join(OUT_OF_BIOME)} ({options.epochs} epochs)")
    document = _grid(
        options,
        world,
        [{"name": "zero_shot", "shots": [0]}],
        {},
        options.epochs,
        None,
        CHECKPOINT["zero_shot"],
    )
    run = _run_grid(out, "zero_shot", document, say) / f"zero_shot_n0_seed{options.seed}"
    row = {**iou_row("segmenter", 0, _metrics(run)), "picks": None}
    return Runs(zero_shot=run, rows=[row])


def select_shots(
    out: Path, *, options: DemoOptions, world: dict[str, Path], runs: Runs, say: Say
) -> dict[int, pd.DataFrame]:
    """``fewshot select`` on the survey for the zero-shot model, one batch per shot count.

    Each batch is written as ``fewshot select`` writes it (``select/b<n>``: selection.csv,
    pre-annotations, preview) and labelled by ``fewshot synth frames-to-dataset`` into
    ``labelled/select_b<n>`` (the sparse labeller of the picks).

    Returns:
        shots -> the selection table of that batch.
    """
    from fewshot_seg.labels.sparsify import SparsifyOptions
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.select.selection import SelectOptions, measure_frames, select_frames
    from fewshot_seg.synth.labeller import frames_to_dataset

    checkpoint = RunFolder(runs.zero_shot).checkpoint(CHECKPOINT["zero_shot"])
    config = load_select_config(options.select_config)
    batches: dict[int, pd.DataFrame] = {}
    budgets = sorted({n for n in options.shots if n > 0})
    against = tuple(world[f"datasets/{b}"] for b in OUT_OF_BIOME)
    # scale None: the frames at the size the model was validated at, as `fewshot select`.
    select = SelectOptions(budget=max(budgets, default=1), min_gap_s=2.0, against=against)
    # One forward pass per frame serves every budget: the measurement does not depend on it.
    measured = (
        measure_frames(world["survey"], checkpoint, options=select, config=config)
        if budgets
        else None
    )
    for shots in budgets:
        say(f"fewshot select: {shots} frames of the survey for the zero-shot model")
        batches[shots] = select_frames(
            world["survey"],
            checkpoint,
            out / "select" / f"b{shots}",
            options=replace(select, budget=shots),
            config=config,
            measured=measured,
        )
        frames_to_dataset(
            world["survey"],
            out / "labelled" / f"select_b{shots}",
            stamps=batches[shots]["stamp_ns"].astype(np.int64).to_numpy(),
            sparsify=SparsifyOptions(workers=options.jobs),  # the labeller's default rules
        )
    return batches


def train_few_shot(
    out: Path,
    *,
    options: DemoOptions,
    world: dict[str, Path],
    runs: Runs,
    batches: dict[int, pd.DataFrame],
    say: Say,
) -> Runs:
    """The few-shot runs from the zero-shot encoder: the picks, and random frames beside them.

    One grid: per shot count the select picks (``select_b<n>``) and as many random frames of
    the same survey (``random``, drawn with the run's seed from every survey frame, labelled
    by the same rules), each added to the out-of-biome data (80/20 train/val).
    """
    shots = sorted(batches)
    say(f"training the few-shot runs: select and random picks, {', '.join(map(str, shots))} shots")
    pretrained = RunFolder(runs.zero_shot).checkpoint(CHECKPOINT["zero_shot"])
    datasets = {f"select_b{n}": out / "labelled" / f"select_b{n}" for n in shots}
    settings = [
        {"name": f"select_b{n}", "in_biome": f"select_b{n}", "shots": [len(batches[n])]}
        for n in shots
    ]
    datasets["survey_frames"] = world["survey_frames"]
    settings.append({"name": "random", "in_biome": "survey_frames", "shots": shots})
    document = _grid(
        options,
        world,
        settings,
        datasets,
        options.finetune_epochs,
        pretrained,
        CHECKPOINT["few_shot"],
    )
    folder = _run_grid(out, "few_shot", document, say, jobs=options.parallel_runs())
    seed = options.seed
    for n in shots:
        runs.few_shot[("select", n)] = folder / f"select_b{n}_n{len(batches[n])}_seed{seed}"
        runs.few_shot[("random", n)] = folder / f"random_n{n}_seed{seed}"
    for picks in PICKS:
        for n in shots:
            metrics = _metrics(runs.few_shot[(picks, n)])
            runs.rows.append({**iou_row("segmenter", n, metrics), "picks": picks})
    return runs


def _training_pairs(run: Path) -> list[tuple[Path, Path]]:
    """(image, label) of the training samples of a run (its ``composition.csv``)."""
    frame = pd.read_csv(run / "composition.csv", dtype=str, keep_default_na=False)
    frame = frame[frame["role"] == "train"]
    return [(Path(i), Path(lab)) for i, lab in zip(frame["image"], frame["label"], strict=True)]


def colour_baseline_rows(out: Path, world: dict[str, Path], runs: Runs) -> list[dict]:
    """The colour-only baseline fitted on each run's sparse labels, scored on the same split."""
    from fewshot_seg.evaluate.colour_baseline import evaluate_colour_baseline, fit_colour_baseline
    from fewshot_seg.evaluate.evaluate import EvalOptions

    num_classes = len(runs.rows[0]["iou"])
    cells: list[tuple[str | None, int, Path]] = [(None, 0, runs.zero_shot)]
    cells += [(picks, n, run) for (picks, n), run in runs.few_shot.items()]
    rows = []
    for picks, n, run in cells:
        baseline = fit_colour_baseline(_training_pairs(run), num_classes=num_classes)
        name = f"n{n}" if picks is None else f"{picks}_n{n}"
        result = evaluate_colour_baseline(
            baseline, world["test"], out / "colour_baseline" / name, options=EvalOptions(samples=0)
        )
        rows.append({**iou_row("colour_baseline", n, result.metrics), "picks": picks})
    return rows


def sparse_composition(world: dict[str, Path], labelled: Path) -> pd.DataFrame:
    """The ``fewshot stats`` table by biome: the out-of-biome sets and the labelled picks."""
    from fewshot_seg.labels.stats import dataset_stats

    return dataset_stats([*(world[f"datasets/{b}"] for b in OUT_OF_BIOME), labelled], by="biome")


@dataclass
class DriveMaps:
    """The scores of the demo's maps (:class:`~fewshot_seg.mapping.map_eval.MapScore` lists).

    Attributes:
        checkpoint: the few-shot model the drives were segmented by.
        picks: ``(picks, shots)`` of its run.
        popup: the popup drive, range and Bayesian fusion.
        crossing: the creek crossing, range and Bayesian fusion.
        simulated: the popup drive fused from the log's simulated segmenter.
    """

    checkpoint: Path
    picks: tuple[str, int]
    popup: list
    crossing: list
    simulated: list


def _map_and_score(log: Path, folder: Path, options: DemoOptions, checkpoint: Path | None) -> list:
    """Map ``log`` with range and Bayesian fusion into ``folder/{range,bayes}``, score both.

    Segmented by ``checkpoint`` (None: the log's simulated semantics), classes from points
    within the demo's semantic range (:meth:`DemoOptions.map_options`); scored against the
    ground truth into ``folder/eval``.
    """
    from fewshot_seg.mapping.build_map import build_map
    from fewshot_seg.mapping.map_eval import evaluate_map
    from fewshot_seg.mapping.map_eval_report import write_map_eval

    scores = []
    for fusion in ("range", "bayes"):
        build_map(log, folder / fusion, options.map_options(fusion, checkpoint))
        scores += evaluate_map(folder / fusion, log, compare=())
    write_map_eval(scores, folder / "eval", map_path=folder / "range", log_path=log)
    return scores


def map_drives(
    out: Path, *, options: DemoOptions, world: dict[str, Path], runs: Runs, say: Say
) -> DriveMaps:
    """Both drives mapped with the demo's few-shot model (``fewshot map``, ``fewshot map-eval``).

    The model is :meth:`Runs.map_model`'s: the most shots `fewshot select` picked. With
    ``--checkpoint`` the map segments the camera images itself, whatever ``semantics/`` the
    log holds; the popup drive is also mapped from those (the simulated segmenter).
    """
    key = runs.map_model()
    checkpoint = RunFolder(runs.few_shot[key]).checkpoint(CHECKPOINT["few_shot"])
    say(f"mapping both drives with the {key[1]}-shot {key[0]} model, range and Bayesian fusion")
    popup = _map_and_score(world["popup"], out / "maps" / "popup", options, checkpoint)
    crossing = _map_and_score(world["water"], out / "maps" / "water_crossing", options, checkpoint)
    # The same drive with the log's simulated segmenter: what the fusion rule itself does
    # with the hazard, whatever the model.
    say("mapping the popup drive from the simulated segmenter's semantics, range vs bayes")
    simulated = _map_and_score(world["popup"], out / "maps" / "simulated", options, None)
    return DriveMaps(checkpoint, key, popup, crossing, simulated)
