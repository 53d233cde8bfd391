"""The label-efficiency experiment.

Are the frames `fewshot select` picks worth more than random frames of the same drive?

One command (``fewshot experiment configs/experiments/select_vs_random.yaml --out DIR``)
builds the synthetic world and runs everything:

1. the out-of-biome datasets (``fewshot synth dataset`` of the demo's ``OUT_OF_BIOME``
   biomes, their ``sparse6`` labels), and in the new biome (the demo's ``NEW_BIOME``) three
   drives with camera labels (``fewshot synth log --labels``): a survey (two pop-up rocks,
   each with a reverse, a safety driver's intervention, then a plain drive) to choose frames
   from, a held-out survey of other worlds (every frame, dense labels: the test set), and a
   ``popup`` drive for the learned map's hazard response;
2. per seed, the zero-shot model: the demo's recipe (``configs/train/demo_cpu.yaml`` and the
   demo's size overrides) trained on the out-of-biome data (a ``fewshot experiment`` grid);
3. per seed, strategy and budget, the frames: ``select`` (``fewshot select``'s default
   scoring with the seed's zero-shot model), ``uncertainty`` (the share of pixels below the
   0.5 rule alone, no diversity term), ``select-no-<signal>`` (the default with one signal's
   weight 0: the ablation), each ranked from one forward pass per frame; ``random``: the
   budget drawn uniformly from every frame of the survey with the run's seed. The picks are
   labelled by :func:`fewshot_seg.synth.labeller.frames_to_dataset` (the log's ground truth
   through ``fewshot sparsify`` and the ours10 -> offroad6 remap);
4. per seed, the few-shot runs (a ``fewshot experiment`` grid): the out-of-biome data plus
   the picks (80/20 train/val, as every in-biome set), starting from the zero-shot run's
   encoder, scored on the held-out drive at the 0.5 rule; each model also maps the popup
   drive (range fusion) and ``fewshot map-eval`` gives its hazard response;
5. ``results.csv`` (one row per run), ``summary.csv`` and ``report.md`` (mean ± sd over
   seeds per strategy and budget, select against random paired by seed, the ablation) and
   ``miou_vs_budget.png`` (:mod:`fewshot_seg.workflows.frame_selection_report`).

Every stage writes atomically and is skipped when its output exists, and the grids resume
interrupted training, so rerunning the command continues a killed experiment.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.workflows.frame_selection_config import (
    SelectionExperiment,
    load_selection_experiment,
    strategy_config,
)
from fewshot_seg.workflows.frame_selection_layout import (
    picked_count,
    run_dir,
    zero_shot_dir,
)
from fewshot_seg.workflows.frame_selection_report import write_report

__all__ = ["SelectionExperiment", "load_selection_experiment", "run_selection_experiment"]

Step = Callable[[str], None]


def _timed(seconds: dict[str, float], name: str, since: float) -> float:
    now = time.perf_counter()
    seconds[name] = seconds.get(name, 0.0) + now - since
    return now


def build_world(experiment: SelectionExperiment, root: Path, step: Step) -> dict:
    """The datasets and drives of the experiment under ``root`` (each skipped when present).

    :func:`fewshot_seg.workflows.new_biome_world.build_world`, the demo's world.

    Returns:
        {"datasets": {biome: sparse6 folder}, "survey", "test_drive", "popup": log folders,
        "survey_frames": every survey frame, sparse (the random strategy's pool),
        "test": the held-out drive's frames, dense, split test}.
    """
    from fewshot_seg.synth.log import LogOptions
    from fewshot_seg.workflows.new_biome_world import WorldSpec
    from fewshot_seg.workflows.new_biome_world import build_world as build

    drive = experiment.drive
    spec = WorldSpec(
        out_of_biome=experiment.out_of_biome,
        new_biome=experiment.new_biome,
        images=experiment.images,
        size=experiment.size,
        seed=experiment.world_seed,
        drive=LogOptions(
            rate_hz=drive["rate_hz"],
            azimuth_steps=int(drive["azimuth_steps"]),
            camera_pitch_deg=drive["camera_pitch_deg"],
        ),
        drives=("survey", "test_drive", *(("popup",) if experiment.hazard_map else ())),
        sparsify=experiment.sparsify,
    )
    # ``jobs`` processes render the pieces as they train the runs: 1 keeps the whole
    # experiment in this process (at a toy size a pool's start is most of the world's time).
    paths = build(spec, root, step=step, workers=experiment.jobs)
    return {
        "datasets": {b: paths[f"datasets/{b}"] for b in experiment.out_of_biome},
        **{k: v for k, v in paths.items() if not k.startswith("datasets/")},
    }


def _grid(
    experiment: SelectionExperiment,
    world: dict,
    settings: list,
    datasets: dict,
    seeds: list[int],
    epochs: int,
    pretrained: Path | None,
) -> dict:
    """A ``fewshot experiment`` grid document with the demo's recipe overrides."""
    from fewshot_seg.workflows.demo import CHECKPOINT, DemoOptions, recipe_overrides

    # The demo's own overrides (epochs, scale and crop from its size) and checkpoint
    # choice, so that this experiment follows the demo's recipe as it is retuned.
    demo = DemoOptions(size=experiment.size, overrides=experiment.overrides)
    recipe = recipe_overrides(demo, epochs, pretrained)
    return {
        "name": experiment.name,
        "train": experiment.train,
        "set": recipe,
        "datasets": {
            **{f"{b}_sparse": str(p) for b, p in world["datasets"].items()},
            "test": str(world["test"]),
            **{k: str(v) for k, v in datasets.items()},
        },
        "settings": settings,
        "seeds": seeds,
        "checkpoint": CHECKPOINT["zero_shot" if pretrained is None else "few_shot"],
        "eval": experiment.eval,
    }


def _run_grid(document: dict, folder: Path, step: Step, jobs: int = 1) -> None:
    from fewshot_seg.workflows.experiment import load_experiment, run_experiment
    from fewshot_seg.workflows.launch import LaunchOptions

    folder.mkdir(parents=True, exist_ok=True)
    config = folder.parent / f"{folder.name}.yaml"
    atomic_write_text(config, yaml.safe_dump(document, sort_keys=False))
    run_experiment(load_experiment(config), folder, step=step, launch=LaunchOptions(jobs=jobs))


def pick_strategy_frames(
    experiment: SelectionExperiment,
    world: dict,
    checkpoint: Path,
    *,
    folder: Path,
    budgets: dict[str, tuple[int, ...]],
) -> dict[tuple[str, int], Path]:
    """The picked-frame datasets of the ranked strategies for one zero-shot model.

    Returns:
        (strategy, budget) -> the dataset folder of its picks (``folder/<s>_b<n>/dataset``,
        beside its ``selection.csv``).
    """
    from fewshot_seg.select.frames import camera_truth
    from fewshot_seg.select.outputs import preannotation_scores
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.select.selection import SelectOptions, measure_frames, rank_frames
    from fewshot_seg.synth.labeller import frames_to_dataset

    out = {(s, b): folder / f"{s}_b{b}" / "dataset" for s, bs in budgets.items() for b in bs}
    todo = [key for key, path in out.items() if not path.exists()]
    if not todo:
        return out
    base = load_select_config(experiment.select_config)
    options = SelectOptions(
        budget=1,
        min_gap_s=experiment.min_gap_s,
        against=tuple(world["datasets"].values()),
    )  # scale None: the checkpoint's validation size, as `fewshot select` resizes the frames
    measured = measure_frames(world["survey"], checkpoint, options=options, config=base)
    truth = camera_truth(measured.source, measured.ontology)
    for strategy, budget in todo:
        config = strategy_config(strategy, base, experiment.variants)
        selection, _, picks = rank_frames(
            measured, config=config, budget=budget, min_gap_s=experiment.min_gap_s
        )
        if truth is not None:  # what the pre-annotations of the picks would save
            scores = preannotation_scores(
                measured.predictor,
                measured.source,
                picks,
                ontology=measured.ontology,
                config=config,
                truth=truth,
            )
            selection["preannotated_share"] = [share for share, _ in scores]
            selection["preannotation_accuracy"] = [accuracy for _, accuracy in scores]
        cell = folder / f"{strategy}_b{budget}"
        cell.mkdir(parents=True, exist_ok=True)
        # The columns of `fewshot select`'s selection.csv, which frames_to_dataset also reads.
        atomic_write_text(cell / "selection.csv", selection.to_csv(index=False))
        frames_to_dataset(
            world["survey"],
            out[(strategy, budget)],
            stamps=selection["stamp_ns"].astype(np.int64).to_numpy(),
            camera=measured.source.camera,
            sparsify=experiment.sparsify,
        )
    return out


def hazard_response(out: Path, run: Path, popup: Path) -> dict[str, Any]:
    """The popup drive mapped with ``run``'s checkpoint and scored by ``fewshot map-eval``.

    The map is the demo's choice (range fusion, the demo's semantic range); the score is kept
    in ``maps/<run>/hazard.json`` (reused when present).
    """
    from fewshot_seg.mapping.build_map import build_map
    from fewshot_seg.mapping.map_eval import evaluate_map
    from fewshot_seg.workflows.demo import CHECKPOINT, DemoOptions
    from fewshot_seg.workflows.experiment import checkpoint_of

    folder = out / "maps" / run.name
    saved = folder / "hazard.json"
    if saved.is_file():
        return json.loads(saved.read_text(encoding="utf-8"))
    checkpoint = checkpoint_of(run, CHECKPOINT["few_shot"])
    build_map(
        popup, folder / "range", DemoOptions().map_options("range", checkpoint), overwrite=True
    )
    score = evaluate_map(folder / "range", popup, compare=())[0]
    result = {
        "hazard_response_frames": score.hazard_response_frames,
        "hazard_obstacle_fraction": score.hazard_obstacle_fraction,
        "hazard_prealarm_fraction": score.hazard_prealarm_fraction,
        "map_miou": score.miou,
    }
    atomic_write_text(saved, json.dumps(result) + "\n")
    return result


def _hazard_job(job: tuple[Path, Path, Path, int]) -> dict[str, Any]:
    """:func:`hazard_response` in a worker process, with its share of the torch threads."""
    import torch

    out, run, popup, threads = job
    torch.set_num_threads(threads)
    return hazard_response(out, run, popup)


def run_selection_experiment(
    experiment: SelectionExperiment, out: str | os.PathLike[str], step: Step | None = None
) -> Path:
    """Run (or continue) the experiment into ``out``; returns the path of ``report.md``."""
    import torch

    from fewshot_seg.core.devices import choose_threads
    from fewshot_seg.workflows.demo import CHECKPOINT
    from fewshot_seg.workflows.experiment import checkpoint_of

    step = step or (lambda text: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "experiment.yaml", yaml.safe_dump(experiment.document, sort_keys=False))
    seconds: dict[str, float] = {}
    started = t = time.perf_counter()
    threads_before = torch.get_num_threads()
    from fewshot_seg.core.parallel import default_workers, parallel_map, threads_per_worker

    threads = choose_threads(experiment.threads)
    torch.set_num_threads(threads)
    jobs = experiment.jobs or default_workers()
    try:
        world = build_world(experiment, out / "world", step)
        t = _timed(seconds, "world", t)
        biomes = [f"{b}_sparse" for b in experiment.out_of_biome]
        zero = [{"name": "zero_shot", "out_of_biome": biomes, "shots": [0], "test": "test"}]
        step("zero-shot models (out-of-biome data only), one per seed")
        _run_grid(
            _grid(
                experiment,
                world,
                zero,
                {},
                list(experiment.seeds),
                experiment.zero_shot_epochs,
                None,
            ),
            out / "zero_shot",
            step,
            jobs=jobs,
        )
        t = _timed(seconds, "zero-shot training", t)
        ranked: dict[str, list[int]] = {}
        for strategy, budget, _ in experiment.cells():
            if strategy != "random" and budget not in ranked.setdefault(strategy, []):
                ranked[strategy].append(budget)
        for seed in experiment.seeds:
            checkpoint = checkpoint_of(zero_shot_dir(out, seed), CHECKPOINT["zero_shot"])
            step(f"seed {seed}: ranking the survey's frames and labelling the picks")
            picks = pick_strategy_frames(
                experiment,
                world,
                checkpoint,
                folder=out / "picks" / f"seed{seed}",
                budgets={s: tuple(b) for s, b in ranked.items()},
            )
            t = _timed(seconds, "selection and labelling", t)
            settings, datasets = [], {}
            for (strategy, budget), dataset in picks.items():
                name = f"{strategy}_b{budget}"
                datasets[name] = dataset
                shots = picked_count(out, strategy=strategy, budget=budget, seed=seed)
                settings.append(
                    {
                        "name": name,
                        "out_of_biome": biomes,
                        "in_biome": name,
                        "shots": [shots],
                        "test": "test",
                    }
                )
            random = sorted({b for s, b, _ in experiment.cells() if s == "random"})
            if random:
                datasets["survey_frames"] = world["survey_frames"]
                settings.append(
                    {
                        "name": "random",
                        "out_of_biome": biomes,
                        "in_biome": "survey_frames",
                        "shots": random,
                        "test": "test",
                    }
                )
            step(f"seed {seed}: few-shot runs from the zero-shot encoder")
            document = _grid(
                experiment,
                world,
                settings,
                datasets,
                [seed],
                experiment.finetune_epochs,
                checkpoint,
            )
            _run_grid(document, out / "few_shot" / f"seed{seed}", step, jobs=jobs)
            t = _timed(seconds, "few-shot training", t)
        hazards = {}
        if experiment.hazard_map:
            runs = [zero_shot_dir(out, s) for s in experiment.seeds]
            runs += [
                run_dir(out, strategy=strategy, budget=budget, seed=seed)
                for strategy, budget, seed in experiment.cells()
            ]
            step(f"mapping the popup drive with each of {len(runs)} models ({jobs} at a time)")
            share = threads_per_worker(jobs)  # torch threads per map, as the trainings
            jobs_args = [(out, run, world["popup"], share) for run in runs]
            results = parallel_map(_hazard_job, jobs_args, workers=jobs)
            hazards = {run.name: result for run, result in zip(runs, results, strict=True)}
            t = _timed(seconds, "maps", t)
        seconds["total"] = time.perf_counter() - started
        return write_report(experiment, out, hazards, seconds=seconds, threads=threads)
    finally:
        torch.set_num_threads(threads_before)
