"""`fewshot experiment`: the paper's few-shot grid, train + eval per (setting, shots, seed).

The grid is summarised as Table 1 (mean and spread over seeds) and a plot of mIoU against
shots.

The experiment YAML (``configs/experiments/``) and its loading are in
:mod:`fewshot_seg.workflows.experiment_config`. The experiment folder::

    OUT/
      experiment.yaml                # the config as run
      runs/<setting>_n<shots>_seed<seed>/      # the training run folder (fewshot train)
      runs/<setting>_n<shots>_seed<seed>/eval/ # its fewshot eval report
      results.csv                    # one row per run: mIoU, IoU per class, seconds
      table1.md, table1.csv          # the paper's Table 1, mean and sd over seeds
      miou_vs_shots.png              # mIoU against in-biome shots (matplotlib)

A run whose ``eval/metrics.json`` exists is not repeated, and an interrupted training is
resumed, so rerunning the command continues an interrupted grid.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_path, atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.workflows.experiment_cell import checkpoint_of, train_cell
from fewshot_seg.workflows.experiment_config import (
    Experiment,
    RunSpec,
    Setting,
    eval_options,
    load_experiment,
)
from fewshot_seg.workflows.launch import (
    CellStatus,
    LaunchOptions,
    run_cell,
    run_cells_locally,
    submit_cells,
)

StepCallback = Callable[[str], None]

__all__ = [
    "Experiment",
    "ExperimentResult",
    "RunSpec",
    "Setting",
    "checkpoint_of",
    "experiment_inputs",
    "gather_tables",
    "load_experiment",
    "plot_miou_vs_shots",
    "run_experiment",
    "summarise",
    "table1_document",
    "train_cell",
]

# ----------------------------------------------------------------------------- running


@dataclass
class ExperimentResult:
    """The summary files and tables of a finished grid."""

    out: Path
    results: pd.DataFrame
    table: pd.DataFrame
    table_markdown: str
    table_path: Path
    plot_path: Path | None


def experiment_inputs(experiment: Experiment) -> list[Path]:
    """What a grid reads: its config and the datasets its settings use."""
    return [experiment.path, *(experiment.datasets[n] for n in experiment.used_datasets())]


def run_experiment(
    experiment: Experiment,
    out: str | os.PathLike[str],
    *,
    step: StepCallback | None = None,
    launch: LaunchOptions | None = None,
) -> ExperimentResult:
    """Train and evaluate every cell of the grid, then write the tables and the plot.

    Args:
        experiment: from :func:`load_experiment`.
        out: the experiment folder (created; finished runs in it are reused, interrupted
            ones resumed).
        step: called with a line of text as each run starts and ends.
        launch: where the cells run (default: here, one after another).

    Raises:
        FewshotError: an ``out`` that is, contains or lies inside an input; with the
            submitit launcher, runs that failed (the others are kept: rerun to continue).
    """
    from fewshot_seg.core.atomic import refuse_output_inside_inputs

    step = step or (lambda text: None)
    launch = launch or LaunchOptions()
    launch.check()
    out = Path(out)
    refuse_output_inside_inputs(out, experiment_inputs(experiment))
    eval_options(experiment)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "experiment.yaml", yaml.safe_dump(experiment.document, sort_keys=False))
    todo = [s for s in experiment.runs() if not _done(out, s)]
    # A run that a live process (an earlier command's job) is running is left to it.
    elsewhere = [s.name for s in todo if CellStatus(out, s.name).held()]
    todo = [s for s in todo if s.name not in elsewhere]
    if launch.launcher == "local" and launch.jobs > 1:
        run_cells_locally(experiment, todo, out, jobs=launch.jobs, step=step)
        for spec in todo:
            step(f"{spec.name}: mIoU {_fmt(_metrics(out, spec)['miou'])}")
    elif launch.launcher == "local":
        for spec in todo:
            run_cell(experiment, spec, out, step=step)
            step(f"{spec.name}: mIoU {_fmt(_metrics(out, spec)['miou'])}")
    elif todo:
        failures = submit_cells(experiment, todo, out, options=launch, step=step)
        if failures:
            first = f"{failures[0][0]}: {failures[0][1]}"
            raise FewshotError(
                out,
                f"{len(failures)} of {len(todo)} runs did not finish (first: {first}); "
                f"see fewshot experiment --status {out}, rerun the command to continue them",
            )
    if elsewhere:
        raise FewshotError(
            out,
            f"{len(elsewhere)} runs are being run by another process ({', '.join(elsewhere)}); "
            "rerun the command when they have finished to gather the tables",
        )
    return gather_tables(experiment, out)


def _done(out: Path, spec: RunSpec) -> bool:
    return (out / "runs" / spec.name / "eval" / "metrics.json").is_file()


def _metrics(out: Path, spec: RunSpec) -> dict[str, Any]:
    path = out / "runs" / spec.name / "eval" / "metrics.json"
    return json.loads(path.read_text(encoding="utf-8"))


def gather_tables(experiment: Experiment, out: Path) -> ExperimentResult:
    """``results.csv``, Table 1 and the plot from the finished runs of the grid."""
    rows = []
    for spec in experiment.runs():
        run = out / "runs" / spec.name
        metrics = _metrics(out, spec)
        timing = run / "seconds.json"
        seconds = json.loads(timing.read_text()) if timing.is_file() else {}
        counts = _composition_counts(run)
        rows.append(
            {
                "setting": spec.setting.name,
                "test": spec.setting.test,
                "out_of_biome": counts[0],
                "in_biome": spec.shots,
                "in_biome_trained": counts[1],
                "seed": spec.seed,
                "miou": metrics["miou"],
                **{f"iou_{c}": metrics["iou"][c] for c in metrics["classes"]},
                "unassigned_fraction": metrics["unassigned_fraction"],
                "train_seconds": seconds.get("train"),
                "eval_seconds": seconds.get("eval"),
            }
        )
    classes = list(metrics["classes"])
    results = pd.DataFrame(rows)
    _write_csv(out / "results.csv", results)
    table = summarise(results, classes)
    _write_csv(out / "table1.csv", table)
    markdown = table1_document(experiment, table, classes)
    atomic_write_text(out / "table1.md", markdown)
    plot = plot_miou_vs_shots(table, out / "miou_vs_shots.png", experiment.name)
    return ExperimentResult(out, results, table, markdown, out / "table1.md", plot)


def _fmt(value: float | None) -> str:
    return (
        "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.1f}"
    )


def _composition_counts(run: Path) -> tuple[int, int]:
    from fewshot_seg.evaluate.report import training_counts

    return training_counts(run) or (0, 0)


def _write_csv(path: Path, frame: pd.DataFrame) -> None:
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, float_format="%.4f")
    atomic_write_text(path, buffer.getvalue())


def summarise(results: pd.DataFrame, classes: list[str]) -> pd.DataFrame:
    """Table 1 as numbers: one row per (setting, shots), mean and sd over seeds.

    The spread is the sample standard deviation (ddof 1; NaN with one seed). A class whose
    IoU is null in a run (empty union) is averaged over the runs where it is defined.
    """
    metrics = ["miou", *[f"iou_{c}" for c in classes]]
    groups = results.groupby(["setting", "test", "in_biome"], sort=False)
    table = groups.agg(
        out_of_biome=("out_of_biome", "first"),
        in_biome_trained=("in_biome_trained", "first"),
        seeds=("seed", "count"),
        **{f"{m}_mean": (m, "mean") for m in metrics},
        **{
            f"{m}_sd": (m, lambda v: float(np.std(v.dropna(), ddof=1)) if v.count() > 1 else np.nan)
            for m in metrics
        },
    )
    return table.reset_index()


def _in_biome_cell(shots: int, trained: int) -> str:
    """The N shots and what they became: ``50 (40 train + 10 val)``."""
    shots, trained = int(shots), int(trained)
    return str(shots) if shots == 0 else f"{shots} ({trained} train + {shots - trained} val)"


def _cell(mean: float, sd: float) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    return f"{mean:.1f}" if sd is None or math.isnan(sd) else f"{mean:.1f} ± {sd:.1f}"


def table1_document(experiment: Experiment, table: pd.DataFrame, classes: list[str]) -> str:
    """Table 1 in Markdown: one table per test set, cells ``mean ± sd`` over seeds."""
    from fewshot_seg.evaluate.report import TABLE1_KEYS, table1_markdown

    seeds = ", ".join(str(s) for s in experiment.seeds)
    parts = [f"# {experiment.name}: Table 1\n"]
    for test, group in table.groupby("test", sort=False):
        rows = []
        for record in group.to_dict("records"):
            setting = next(s for s in experiment.settings if s.name == record["setting"])
            source = ", ".join(setting.out_of_biome) or "none"
            rows.append(
                {
                    TABLE1_KEYS[0]: f"{record['out_of_biome']} ({source})",
                    TABLE1_KEYS[1]: _in_biome_cell(record["in_biome"], record["in_biome_trained"]),
                    "mIoU": _cell(record["miou_mean"], record["miou_sd"]),
                    **{c: _cell(record[f"iou_{c}_mean"], record[f"iou_{c}_sd"]) for c in classes},
                }
            )
        caption = (
            f"IoU (%) on {test} at the 0.5 confidence rule (threshold "
            f"{experiment.eval.get('threshold', 0.5)}); mean ± sample sd over seeds {seeds}."
        )
        if experiment.caption:
            caption += " " + " ".join(experiment.caption.split())
        parts.append(f"## Tested on {test}\n\n" + table1_markdown(rows, classes, caption))
    return "\n".join(parts)


def plot_miou_vs_shots(table: pd.DataFrame, path: Path, title: str) -> Path | None:
    """MIoU (mean, sd error bars) against in-biome shots, one line per setting.

    Returns:
        the PNG written, or None when matplotlib is not installed.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return None
    figure = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    for (setting, test), group in table.groupby(["setting", "test"], sort=False):
        group = group.sort_values("in_biome")
        sd = group["miou_sd"].fillna(0.0)
        axes.errorbar(
            group["in_biome"],
            group["miou_mean"],
            yerr=sd,
            marker="o",
            capsize=4,
            label=f"{setting} (test {test})",
        )
    axes.set_xticks(sorted(int(v) for v in table["in_biome"].unique()))
    axes.set_ylim(bottom=0)
    axes.set_xlabel("in-biome samples (shots)")
    axes.set_ylabel("mIoU (%) at p >= 0.5")
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png")
    return path
