"""The stages of ``fewshot demo``, one function each, in the order the demo runs them.

Each stage writes into the demo folder what the command it stands for would write
(``fewshot synth dataset``, ``fewshot experiment``, ``fewshot synth log``, ``fewshot map``,
``fewshot map-eval``, ``fewshot select``) and returns what the report needs.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.workflows.demo_options import (
    BIOMES,
    CHECKPOINT,
    NEW_BIOME,
    OUT_OF_BIOME,
    DemoOptions,
    recipe_overrides,
    setting_name,
)
from fewshot_seg.workflows.demo_report import iou_row

Say = Callable[..., None]
"""Called as ``say(text)`` as a stage starts, ``say(text, advance=False)`` with its news."""


def write_datasets(out: Path, options: DemoOptions, threads: int, say: Say) -> dict[str, str]:
    """The four biomes' synthetic datasets (``fewshot synth dataset``).

    Returns:
        the experiment's dataset names (``<biome>_sparse``, ``<biome>_test``) to folders
        relative to ``out``.
    """
    from fewshot_seg.synth.dataset import DatasetOptions, write_synth_dataset

    datasets: dict[str, str] = {}
    for index, biome in enumerate(BIOMES):
        say(f"rendering {options.images} images of the {biome} biome (fewshot synth dataset)")
        write_synth_dataset(
            out / "datasets" / biome,
            biome,
            options.images,
            options.seed + index,
            # Sparsify / remap of small images in this process when training gets one
            # thread (a loaded machine): a pool's start-up would cost more than the work.
            DatasetOptions(size=options.size, workers=threads),
        )
        datasets[f"{biome}_sparse"] = f"datasets/{biome}/sparse6"
        datasets[f"{biome}_test"] = f"datasets/{biome}/dense6"
    return datasets


def sparse_composition(out: Path, datasets: dict[str, str]) -> pd.DataFrame:
    """The ``fewshot stats`` table of the biomes' sparse labels, by biome."""
    from fewshot_seg.labels.stats import dataset_stats

    return dataset_stats([out / datasets[f"{b}_sparse"] for b in BIOMES], by="biome")


def _experiment_yaml(
    options: DemoOptions,
    datasets: dict[str, str],
    shots: list[int],
    epochs: int,
    pretrained: Path | None,
    checkpoint: str = "best",
) -> dict:
    """One ``fewshot experiment`` grid of the demo.

    The out-of-biome set plus ``shots`` in-biome samples, tested on the new biome;
    ``pretrained``: the encoder to start from.
    """
    return {
        "name": "demo",
        "train": "demo_cpu",
        "set": recipe_overrides(options, epochs, pretrained),
        "datasets": datasets,
        "settings": [
            {
                "name": setting_name(),
                "out_of_biome": [f"{b}_sparse" for b in OUT_OF_BIOME],
                "in_biome": f"{NEW_BIOME}_sparse",
                "shots": shots,
                "test": f"{NEW_BIOME}_test",
            }
        ],
        "seeds": [options.seed],
        "checkpoint": checkpoint,
        "eval": {"threshold": 0.5, "split": "test", "mode": "whole", "samples": 4},
        "caption": (
            "Segmenter (configs/train/demo_cpu.yaml) trained from scratch on this CPU on "
            "synthetic biomes (no pretrained weights are downloaded); the few-shot runs start "
            "from the zero-shot run's encoder. mIoU (%) at the paper's 0.5 confidence rule on "
            f"the {NEW_BIOME} test split (dense labels)."
        ),
    }


def train_and_evaluate(
    out: Path, options: DemoOptions, datasets: dict[str, str], say: Say
) -> tuple[list[dict], dict[int, Path]]:
    """The paper's few-shot experiment (``fewshot experiment``), twice.

    The zero-shot grid trains on the out-of-biome sets; the few-shot grid starts from its
    encoder with the in-biome shots added.

    Returns:
        ``(rows, runs)``: the segmenter's rows of the segmentation table; the run folder of
        each number of shots (0: the zero-shot run).
    """
    from fewshot_seg.workflows.experiment import load_experiment, run_experiment

    rows: list[dict] = []
    runs: dict[int, Path] = {}
    few = sorted({int(n) for n in options.shots if n > 0})  # 0 shots is the zero-shot run
    plan = [("zero_shot", [0], options.epochs), ("few_shot", few, None)]
    for name, shots, epochs in plan:
        if not shots:
            continue
        pretrained = None
        if name == "few_shot":
            pretrained = runs[0] / "checkpoints" / f"{CHECKPOINT['zero_shot']}.safetensors"
            epochs = options.finetune_epochs
        say(f"training and evaluating the Segmenter, {', '.join(map(str, shots))} in-biome shots")
        config = out / f"{name}.yaml"
        document = _experiment_yaml(options, datasets, shots, epochs, pretrained, CHECKPOINT[name])
        atomic_write_text(config, yaml.safe_dump(document, sort_keys=False))
        run_experiment(
            load_experiment(config, data_root=out),
            out / "experiment" / name,
            step=lambda text: say(text, advance=False),
        )
        for n in shots:
            run = out / "experiment" / name / "runs" / f"{setting_name()}_n{n}_seed{options.seed}"
            runs[n] = run
            metrics = json.loads((run / "eval" / "metrics.json").read_text(encoding="utf-8"))
            rows.append(iou_row("segmenter", n, metrics))
    return rows, runs


def _training_pairs(run: Path) -> list[tuple[Path, Path]]:
    """(image, label) of the training samples of a run (its ``composition.csv``)."""
    frame = pd.read_csv(run / "composition.csv", dtype=str, keep_default_na=False)
    frame = frame[frame["role"] == "train"]
    return [(Path(i), Path(lab)) for i, lab in zip(frame["image"], frame["label"], strict=True)]


def colour_baseline_rows(
    out: Path, datasets: dict[str, str], runs: dict[int, Path], num_classes: int
) -> list[dict]:
    """The colour-only baseline fitted on each run's sparse labels, scored on the new biome."""
    from fewshot_seg.evaluate.colour_baseline import evaluate_colour_baseline, fit_colour_baseline
    from fewshot_seg.evaluate.evaluate import EvalOptions

    rows = []
    for n, run in runs.items():
        baseline = fit_colour_baseline(_training_pairs(run), num_classes)
        result = evaluate_colour_baseline(
            baseline,
            out / datasets[f"{NEW_BIOME}_test"],
            out / "colour_baseline" / f"n{n}",
            EvalOptions(samples=0),
        )
        rows.append(iou_row("colour_baseline", n, result.metrics))
    return rows


def _copy_without_semantics(log: Path, dst: Path) -> Path:
    """The log as a vehicle records it: no precomputed semantics, so the model segments."""

    def skip(folder: str, names: list[str]) -> list[str]:
        return ["semantics"] if Path(folder) == log else []

    shutil.copytree(log, dst, ignore=skip)
    return dst


def simulate_drives(out: Path, options: DemoOptions) -> tuple[dict[str, Path], dict[str, Path]]:
    """The ``popup`` and ``water`` drives in the new biome (``fewshot synth log``).

    The drives' camera looks down as the new biome's dataset views do (chaparral: 36
    degrees): in the paper's protocol the in-biome shots are frames of the vehicle's own
    camera, so the model is adapted to the view it maps with. At 6 degrees (a forward
    camera) the same model called 43 % of the shrub pixels obstacle, the rock's voxels were
    obstacle before the rock was in view and both fusion rules marked it at once; at 36
    range fusion marks it in 2 scans and Bayesian fusion in 3 to 11 or never (three world
    seeds, docs/synth.md).

    Returns:
        ``(logs, recorded)``: each scenario's log, and its copy without the simulated
        semantics (what a vehicle records).
    """
    from fewshot_seg.synth.log import write_synth_log

    drive = options.drive_options()
    logs, recorded = {}, {}
    for scenario in ("popup", "water"):
        logs[scenario] = out / "logs" / scenario
        write_synth_log(logs[scenario], scenario, NEW_BIOME, options.seed, drive)
        recorded[scenario] = _copy_without_semantics(
            logs[scenario], out / "logs" / f"{scenario}_camera_only"
        )
    return logs, recorded


@dataclass
class DriveMaps:
    """The scores of the demo's maps (:class:`~fewshot_seg.mapping.map_eval.MapScore` lists).

    Attributes:
        checkpoint: the few-shot model the drives were segmented by.
        popup: the popup drive, range and Bayesian fusion.
        crossing: the creek crossing, range and Bayesian fusion.
        simulated: the popup drive fused from the log's simulated segmenter.
    """

    checkpoint: Path
    popup: list
    crossing: list
    simulated: list


def _map_with_model(log: Path, folder: Path, checkpoint: Path, options: DemoOptions) -> list:
    """Map ``log`` segmented by ``checkpoint`` with range and with Bayesian fusion.

    Into ``folder/range`` and ``folder/bayes`` (:meth:`DemoOptions.map_options`); both are
    scored against the ground truth (``folder/eval``).

    Returns:
        their :class:`~fewshot_seg.mapping.map_eval.MapScore`.
    """
    from fewshot_seg.mapping.build_map import build_map
    from fewshot_seg.mapping.map_eval import evaluate_map, write_map_eval

    scores = []
    for fusion in ("range", "bayes"):
        build_map(log, folder / fusion, options.map_options(fusion, checkpoint))
        scores += evaluate_map(folder / fusion, log, compare=())
    write_map_eval(scores, folder / "eval", folder / "range", log)
    return scores


def map_drives(
    out: Path,
    options: DemoOptions,
    few_shot_run: Path,
    logs: dict[str, Path],
    recorded: dict[str, Path],
    say: Say,
) -> DriveMaps:
    """Both drives mapped with the few-shot model (``fewshot map``, ``fewshot map-eval``).

    The popup drive is also mapped from the log's own simulated semantics.
    """
    from fewshot_seg.mapping.build_map import build_map
    from fewshot_seg.mapping.map_eval import evaluate_map, write_map_eval

    checkpoint = few_shot_run / "checkpoints" / f"{CHECKPOINT['few_shot']}.safetensors"
    say("mapping both drives with the few-shot model, range and Bayesian fusion (fewshot map)")
    scores = _map_with_model(recorded["popup"], out / "maps", checkpoint, options)
    crossing = _map_with_model(
        recorded["water"], out / "maps" / "water_crossing", checkpoint, options
    )
    # The same drive with the log's simulated segmenter: what the fusion rule itself does
    # with the hazard, whatever the model.
    say("mapping the drive with the simulated segmenter's semantics, range vs bayes")
    log = logs["popup"]
    build_map(log, out / "maps" / "simulated_range", options.map_options("range"))
    simulated = evaluate_map(out / "maps" / "simulated_range", log)
    write_map_eval(
        simulated, out / "maps" / "simulated_eval", out / "maps" / "simulated_range", log
    )
    return DriveMaps(checkpoint, scores, crossing, simulated)


def select_next(
    out: Path, datasets: dict[str, str], zero_shot_run: Path, recorded: dict[str, Path]
) -> tuple[pd.DataFrame, Path]:
    """The frames of the popup drive worth labelling next, for the zero-shot model.

    Returns:
        ``(selection, checkpoint)``: the ``fewshot select`` table and the model's checkpoint.
    """
    from fewshot_seg.select.selection import SelectOptions, select_frames

    zero_shot = zero_shot_run / "checkpoints" / f"{CHECKPOINT['zero_shot']}.safetensors"
    selection = select_frames(
        recorded["popup"],
        zero_shot,
        out / "select",
        SelectOptions(
            budget=6,
            min_gap_s=2.0,
            against=tuple(out / datasets[f"{b}_sparse"] for b in OUT_OF_BIOME),
        ),
    )
    return selection, zero_shot
