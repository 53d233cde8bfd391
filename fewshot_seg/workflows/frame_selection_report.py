"""The tables and the plot of the label-efficiency experiment, from its finished runs.

The experiment itself is :mod:`fewshot_seg.workflows.frame_selection`.

``results.csv``: one row per run (strategy, budget, frames picked, seed, mIoU and IoU per
class at the 0.5 rule on the held-out drive, the popup map's hazard response);
``summary.csv``: mean and sample sd over seeds per (strategy, budget); ``report.md``: those,
select against random paired by seed (each seed's select and random runs start from the
same zero-shot model), the per-signal ablation and the time; ``miou_vs_budget.png``: mIoU
and obstacle IoU against the budget, one line per strategy, from the zero-shot score at 0.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fewshot_seg.core.atomic import atomic_path, atomic_write_text
from fewshot_seg.formats.eval_report import read_eval_metrics
from fewshot_seg.workflows.frame_selection_layout import run_dir, selection_csv, zero_shot_dir

if TYPE_CHECKING:
    from fewshot_seg.workflows.frame_selection_config import SelectionExperiment

#: The figures of the tables: (results column, heading).
FIGURES = (("miou", "mIoU"), ("iou_obstacle", "obstacle IoU"), ("iou_water", "water IoU"))
HAZARD = "hazard_response_frames"
#: Per run means over the picks (strategies ranked by `fewshot select`'s code).
PREANNOTATION = ("preannotated_share", "preannotation_accuracy")


def results_table(
    experiment: SelectionExperiment, out: Path, hazards: dict[str, dict]
) -> pd.DataFrame:
    """One row per run.

    The zero-shot runs (strategy ``zero-shot``, budget 0), then every few-shot cell of the
    experiment.
    """
    cells = [("zero-shot", 0, seed) for seed in experiment.seeds] + experiment.cells()
    rows = []
    for strategy, budget, seed in cells:
        chosen = pd.DataFrame()  # the picks of a ranked strategy (random and zero-shot: none)
        if strategy == "zero-shot":
            run, picked = zero_shot_dir(out, seed), 0
        elif strategy == "random":
            run, picked = run_dir(out, strategy=strategy, budget=budget, seed=seed), budget
        else:
            run = run_dir(out, strategy=strategy, budget=budget, seed=seed)
            chosen = pd.read_csv(selection_csv(out, strategy=strategy, budget=budget, seed=seed))
            picked = len(chosen)  # fewshot select picks fewer when the gap leaves no more
        metrics = read_eval_metrics(run / "eval")
        hazard = hazards.get(run.name, {})
        rows.append(
            {
                "strategy": strategy,
                "budget": budget,
                "picked": picked,
                "seed": seed,
                "miou": metrics["miou"],
                **{f"iou_{c}": metrics["iou"][c] for c in metrics["classes"]},
                HAZARD: hazard.get(HAZARD),
                "hazard_obstacle_fraction": hazard.get("hazard_obstacle_fraction"),
                "hazard_prealarm_fraction": hazard.get("hazard_prealarm_fraction"),
                "map_miou": hazard.get("map_miou"),
                **{
                    key: float(chosen[key].mean()) if key in chosen else math.nan
                    for key in PREANNOTATION
                },
                "run": str(run.relative_to(out)),
            }
        )
    return pd.DataFrame(rows)


def _sd(values: pd.Series) -> float:
    values = values.dropna()
    return float(np.std(values, ddof=1)) if len(values) > 1 else math.nan


def summarise(results: pd.DataFrame) -> pd.DataFrame:
    """Mean and sample sd (ddof 1; NaN with one seed) per (strategy, budget).

    In the order of the results; the hazard response over the runs whose map marked the rock at
    all (``hazard_never``: the others).
    """
    figures = [name for name, _ in FIGURES] + [HAZARD]
    figures += ["hazard_prealarm_fraction", "map_miou", *PREANNOTATION]
    results = results.copy()
    for name in figures:
        results[name] = pd.to_numeric(results[name], errors="coerce")
    groups = results.groupby(["strategy", "budget"], sort=False)
    table = groups.agg(
        seeds=("seed", "count"),
        picked=("picked", "mean"),
        hazard_never=(HAZARD, lambda v: int(v.isna().sum())),
        **{f"{m}_mean": (m, "mean") for m in figures},
        **{f"{m}_sd": (m, _sd) for m in figures},
    )
    return table.reset_index()


def _cell(mean: float, sd: float, digits: int = 1) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    return f"{mean:.{digits}f}" if math.isnan(sd) else f"{mean:.{digits}f} ± {sd:.{digits}f}"


def _percent(row: dict, name: str) -> str:
    """Mean ± sd of a 0..1 figure of the summary, in percent."""
    return _cell(100 * row[f"{name}_mean"], 100 * row[f"{name}_sd"])


def _hazard_cell(row: dict) -> str:
    cell = _cell(row[f"{HAZARD}_mean"], row[f"{HAZARD}_sd"])
    return cell + (f" ({row['hazard_never']} never)" if row["hazard_never"] else "")


def paired_differences(results: pd.DataFrame, strategy: str, against: str) -> pd.DataFrame:
    """Per budget both strategies ran.

    The per-seed difference ``strategy - against`` of each figure, mean and sd over seeds, and
    the seeds where ``strategy`` had the higher mIoU.
    """
    keys = ["budget", "seed"]
    a = results[results["strategy"] == strategy].set_index(keys)
    b = results[results["strategy"] == against].set_index(keys)
    common = a.index.intersection(b.index)
    rows = []
    for budget in sorted({k[0] for k in common}):
        index = [k for k in common if k[0] == budget]
        row: dict[str, Any] = {"budget": budget, "seeds": len(index)}
        for name, _ in FIGURES:
            diff = a.loc[index, name].astype(float) - b.loc[index, name].astype(float)
            row[f"{name}_mean"], row[f"{name}_sd"] = float(diff.mean()), _sd(diff)
            if name == "miou":
                row["wins"] = int((diff > 0).sum())
        rows.append(row)
    return pd.DataFrame(rows)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def report_markdown(
    experiment: SelectionExperiment,
    results: pd.DataFrame,
    summary: pd.DataFrame,
    *,
    seconds: dict[str, float],
    threads: int,
    plot: Path | None,
) -> str:
    """``report.md``: the protocol, the tables and the time."""
    seeds = ", ".join(str(s) for s in experiment.seeds)
    parts = [
        f"# {experiment.name}: does `fewshot select` choose better shots than chance?\n",
        f"Generated by `fewshot experiment {experiment.path.name} --out DIR`. The tiny "
        f"Segmenter (`{experiment.train}` with the demo's overrides) trained "
        f"{experiment.zero_shot_epochs} epochs on {', '.join(experiment.out_of_biome)} "
        f"({experiment.images} synthetic images each, sparse labels) is the zero-shot model; "
        f"in {experiment.new_biome} a survey drive (two pop-up rocks, a reverse each, an "
        "intervention) is the pool the frames are chosen from. Each budget's frames are "
        "labelled from the drive's ground truth by the sparsify rules, added to the "
        f"out-of-biome data (80/20 train/val) and trained {experiment.finetune_epochs} "
        "epochs from the zero-shot encoder. IoU (%) at the 0.5 rule on a held-out survey "
        f"of other {experiment.new_biome} worlds (dense labels); hazard response: scans from "
        "the rock's close view until the range-fusion map of a popup drive, segmented by "
        f"the run's model, marks it obstacle. Mean ± sample sd over seeds {seeds}.\n",
    ]
    rows = []
    for r in summary.to_dict("records"):
        rows.append(
            [r["strategy"], str(r["budget"]), f"{r['picked']:.0f}"]
            + [_cell(r[f"{name}_mean"], r[f"{name}_sd"]) for name, _ in FIGURES]
            + [_hazard_cell(r), _percent(r, "hazard_prealarm_fraction")]
            + [_cell(r["map_miou_mean"], r["map_miou_sd"])]
        )
    header = ["strategy", "budget", "frames", *(h for _, h in FIGURES),
              "hazard response (scans)", "pre-alarm %", "map mIoU"]  # fmt: skip
    parts.append("## Results\n\n" + _table(header, rows))
    if plot is not None:
        parts.append(f"![mIoU and obstacle IoU against the budget]({plot.name})\n")
    saved = summary.dropna(subset=["preannotated_share_mean"])
    if len(saved):
        rows = [
            [
                r["strategy"],
                str(r["budget"]),
                _percent(r, "preannotated_share"),
                _percent(r, "preannotation_accuracy"),
            ]  # fmt: skip
            for r in saved.to_dict("records")
        ]
        parts.append(
            "## What a labeller saves\n\nThe pre-annotations `fewshot select` writes for the "
            "picks (the zero-shot model's confident prediction as polygons), against the "
            "frames' ground truth: the share of each frame they cover, and the share of the "
            "covered pixels whose class is right; mean over the picks, then over the seeds.\n\n"
            + _table(["strategy", "budget", "pre-annotated %", "right %"], rows)
        )
    ranked = [s for s in experiment.strategies if s != "random"]
    pairs = [(s, "random") for s in ranked] + [("select", "uncertainty")]
    present = set(results["strategy"])
    for strategy, other in pairs:
        if strategy not in present or other not in present:
            continue
        diff = paired_differences(results, strategy, other)
        if len(diff):
            rows = [
                [str(r["budget"])]
                + [_cell(r[f"{name}_mean"], r[f"{name}_sd"]) for name, _ in FIGURES]
                + [f"{r['wins']} of {r['seeds']}"]
                for r in diff.to_dict("records")
            ]
            header = ["budget", *(f"Δ {h}" for _, h in FIGURES), f"seeds {strategy} higher"]
            parts.append(
                f"## {strategy} − {other}, paired by seed\n\nPer seed both start from the same "
                "zero-shot model; the difference of their scores, mean ± sd.\n\n"
                + _table(header, rows)
            )
    ablation = results[results["strategy"].str.startswith("select-no-")]
    for budget in sorted(ablation["budget"].unique()):
        rows = []
        for strategy in ablation[ablation["budget"] == budget]["strategy"].unique():
            diff = paired_differences(results, strategy, "select")
            diff = diff[diff["budget"] == budget]
            if not len(diff):
                continue
            r = diff.iloc[0]
            mine = summary[(summary["strategy"] == strategy) & (summary["budget"] == budget)].iloc[
                0
            ]
            rows.append(
                [strategy, _cell(mine["miou_mean"], mine["miou_sd"])]
                + [_cell(r[f"{name}_mean"], r[f"{name}_sd"]) for name, _ in FIGURES]
            )
        parts.append(
            f"## Per-signal ablation, budget {budget}\n\nEach row sets one signal's weight "
            "to 0; Δ is the row minus `select` of the same seed.\n\n"
            + _table(["strategy", "mIoU", *(f"Δ {h}" for _, h in FIGURES)], rows)
        )
    timing = [[name, f"{value:.0f}"] for name, value in seconds.items()]
    parts.append(
        f"## Time\n\nThis invocation, {threads} torch thread(s); stages whose outputs "
        "existed were skipped.\n\n" + _table(["stage", "seconds"], timing)
    )
    return "\n".join(parts)


def plot_against_budget(
    summary: pd.DataFrame, *, strategies: tuple[str, ...], path: Path, title: str
) -> Path | None:
    """MIoU and obstacle IoU (mean, sd error bars) against the budget.

    One line per strategy, each starting from the zero-shot score at budget 0. None without
    matplotlib.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return None
    figure = Figure(figsize=(10, 4), dpi=100)
    FigureCanvasAgg(figure)
    zero = summary[summary["strategy"] == "zero-shot"]
    for position, (name, heading) in enumerate(FIGURES[:2], 1):
        axes = figure.add_subplot(1, 2, position)
        for strategy in strategies:
            group = pd.concat([zero, summary[summary["strategy"] == strategy]])
            group = group.sort_values("budget")
            axes.errorbar(
                group["budget"],
                group[f"{name}_mean"],
                yerr=group[f"{name}_sd"].fillna(0.0),
                marker="o",
                capsize=4,
                label=strategy,
            )
        axes.set_xticks(sorted(int(b) for b in summary["budget"].unique()))
        axes.set_ylim(bottom=0)
        axes.set_xlabel("labelled frames of the drive (budget)")
        axes.set_ylabel(f"{heading} (%) at p >= 0.5")
        axes.grid(alpha=0.3)
        axes.legend()
    figure.suptitle(title)
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png")
    return path


def _write_csv(path: Path, frame: pd.DataFrame) -> None:
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, float_format="%.4f")
    atomic_write_text(path, buffer.getvalue())


def write_report(
    experiment: SelectionExperiment,
    out: Path,
    hazards: dict[str, dict],
    *,
    seconds: dict[str, float],
    threads: int,
) -> Path:
    """Write the experiment's tables, plot and report into ``out``; return the report's path.

    The files are ``results.csv``, ``summary.csv``, ``seconds.json``, ``miou_vs_budget.png``
    and ``report.md``.
    """
    results = results_table(experiment, out, hazards)
    _write_csv(out / "results.csv", results)
    summary = summarise(results)
    _write_csv(out / "summary.csv", summary)
    atomic_write_text(out / "seconds.json", json.dumps(seconds, indent=1) + "\n")
    plot = plot_against_budget(
        summary,
        strategies=experiment.strategies,
        path=out / "miou_vs_budget.png",
        title=f"{experiment.name}: new biome {experiment.new_biome}",
    )
    path = out / "report.md"
    atomic_write_text(
        path,
        report_markdown(experiment, results, summary, seconds=seconds, threads=threads, plot=plot),
    )
    return path
