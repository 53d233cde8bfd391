"""The demo's ``report.md`` (tables and pictures) and ``summary.json`` (its figures).

The summary's schema is given in docs/synth.md; each section of the report is built here
from what the demo's steps (:mod:`fewshot_seg.workflows.demo_steps`) measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, SupportsFloat

from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.workflows.demo_options import CHECKPOINT, NEW_BIOME, OUT_OF_BIOME, DemoOptions

if TYPE_CHECKING:  # the demo's CLI imports this module; pandas is imported where used
    import pandas as pd

    from fewshot_seg.mapping.map_eval import MapScore


@dataclass
class DemoReport:
    """Sections of ``report.md``, in order."""

    title: str = "fewshot-seg demo"
    sections: list[tuple[str, str]] = field(default_factory=list)

    def add(self, heading: str, body: str) -> None:
        """Append the section ``heading`` with the markdown ``body``."""
        self.sections.append((heading, body.rstrip() + "\n"))

    def markdown(self) -> str:
        """The whole report."""
        parts = [f"# {self.title}\n"]
        parts += [f"## {heading}\n\n{body}" for heading, body in self.sections]
        return "\n".join(parts)


def _round(value: SupportsFloat | None, digits: int = 2) -> float | None:
    """A JSON number (None for NaN / None)."""
    if value is None:
        return None
    value = float(value)
    return None if value != value else round(value, digits)


def composition_summary(table: pd.DataFrame) -> dict[str, dict[str, float | None]]:
    """The ``composition`` section of summary.json from a ``fewshot stats`` table."""
    out = {}
    for biome, row in table.drop(index="Total").iterrows():
        entry: dict[str, float | None] = {"images": int(row["images"])}
        entry.update({k: _round(v) for k, v in row.items() if k != "images"})
        out[str(biome)] = entry
    return out


def iou_row(model: str, shots: int, metrics: dict) -> dict:
    """One row of the segmentation table from a ``metrics.json`` (IoUs in %)."""
    return {
        "model": model,
        "shots": int(shots),
        "iou": {c: _round(metrics["iou"][c]) for c in metrics["classes"]},
        "miou": _round(metrics["miou"]),
    }


def map_summary(score: MapScore) -> dict[str, Any]:
    """A map's entry in summary.json from its :class:`~fewshot_seg.mapping.map_eval.MapScore`."""
    return {
        "hazard_response_frames": score.hazard_response_frames,
        "reverse_degraded_fraction": _round(score.reverse_degraded_fraction, 4),
        "hazard_obstacle_fraction": _round(score.hazard_obstacle_fraction, 4),
        "hazard_prealarm_fraction": _round(score.hazard_prealarm_fraction, 4),
        "iou": {c: _round(v) for c, v in score.iou.items()},
        "miou": _round(score.miou),
    }


def segmentation_markdown(rows: list[dict]) -> str:
    """The segmentation table of the report: one line per (model, picks, shots)."""
    classes = list(rows[0]["iou"])
    header = ["model", "picks", "in-biome shots", *classes, "mIoU"]
    lines = ["| " + " | ".join(header) + " |", "|---|---" + "|---:" * (len(header) - 2) + "|"]
    for row in rows:
        cells = [row["model"], row.get("picks") or "–", str(row["shots"])]
        cells += ["–" if row["iou"][c] is None else f"{row['iou'][c]:.1f}" for c in classes]
        cells.append("–" if row["miou"] is None else f"{row['miou']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_rows(rows: list[dict], path: Path) -> Path | None:
    """MIoU against shots: the segmenter with select and random picks, the colour baseline.

    Each line starts at its zero-shot score (0 shots).
    """
    import pandas as pd

    from fewshot_seg.workflows.experiment import plot_miou_vs_shots

    points = []
    for r in rows:
        lines = [r["picks"]] if r["picks"] else ["select", "random"]
        for picks in lines:
            points.append(
                {
                    "setting": f"{r['model']} ({picks} picks)",
                    "test": NEW_BIOME,
                    "in_biome": r["shots"],
                    "miou_mean": r["miou"],
                    "miou_sd": float("nan"),
                }
            )
    return plot_miou_vs_shots(pd.DataFrame(points), path, f"new biome: {NEW_BIOME}")


def figure(title: str, path: Path | None, root: Path) -> str:
    """A picture of the report (relative to ``root``), or a note that it was not drawn."""
    if path is None or not Path(path).is_file():
        return f"*{title}: not drawn (matplotlib missing)*\n\n"
    return f"**{title}**\n\n![{title}]({Path(path).relative_to(root)})\n\n"


def _reach_text(semantic_range: float | None) -> str:
    if semantic_range is None:
        return ""
    return f", classes from LiDAR points within {semantic_range:g} m (`--semantic-range`)"


def datasets_section(options: DemoOptions, composition: pd.DataFrame, shots: int) -> str:
    """The "Datasets" section: the labelled data's composition beside the paper's Table 2.

    The out-of-biome datasets, and in the new biome the ``shots`` frames ``fewshot select``
    picked, labelled sparsely.
    """
    from fewshot_seg.labels.stats import to_markdown
    from fewshot_seg.synth.biomes import paper_composition

    table2 = paper_composition()

    paper = "\n".join(
        f"| {b} | " + " | ".join(f"{v:.1f}" for v in row.values()) + " |"
        for b, row in table2.items()
    )
    pitch = options.drive_options().camera_pitch_deg
    return (
        "Out of biome: "
        + ", ".join(f"**{b}**" for b in OUT_OF_BIOME)
        + f", {options.images} images each at {options.size[0]}x{options.size[1]} "
        "(`fewshot synth dataset`), labelled sparsely and coarsely by the paper's rules "
        f"(`fewshot sparsify`). The new biome, **{NEW_BIOME}**: the drives of the day through "
        f"the vehicle's forward camera ({pitch:g}° down, `fewshot synth log`'s default), a "
        "survey drive to pick shots from, a held-out survey of other worlds (the test split), "
        f"the popup drive and a creek crossing; its row below is the {shots} survey frames "
        "`fewshot select` picked, labelled by the same rules (`fewshot synth "
        "frames-to-dataset`). Composition of the sparse labels (`fewshot stats`, % of "
        "labelled pixels):\n\n"
        + to_markdown(composition)
        + "\nThe paper's Table 2 rows (% of labelled pixels):\n\n"
        + "| biome | "
        + " | ".join(next(iter(table2.values())))
        + " |\n|---"
        + "|---:" * 6
        + "|\n"
        + paper
        + "\n"
    )


def segmentation_section(options: DemoOptions, rows: list[dict], runs: Any, *, out: Path) -> str:
    """The segmentation section: the table, mIoU against shots, confusions, predictions.

    ``runs`` is the :class:`~fewshot_seg.workflows.demo_steps.Runs` of the demo.
    """
    from fewshot_seg.evaluate.inference import choose_scale  # torch: not at the CLI's start

    picked = runs.map_model()
    few_shot_run, zero_shot_run = runs.few_shot[picked], runs.zero_shot
    plot = plot_rows(rows, out / "miou_vs_shots.png")
    shots = " / ".join(str(n) for n in sorted({n for _, n in runs.few_shot}))
    # The size the checkpoint records (a --set validation.scale=... would change it).
    size = choose_scale(RunFolder(few_shot_run).checkpoint(CHECKPOINT["few_shot"]), None)
    return (
        f"IoU (%) on the held-out {NEW_BIOME} survey (other worlds, forward camera, dense "
        "labels) at the paper's 0.5 confidence rule (`fewshot eval`), the images resized to "
        f"{size.text} for the model (the size its checkpoints were validated at, `--model-scale` "
        "times `--size`; the selection and the maps segment at it too). *segmenter*: trained on "
        f"the three out-of-biome biomes' sparse labels ({options.epochs} epochs), then, from "
        f"that encoder, with {shots} sparse frames of the survey drive added "
        f"({options.finetune_epochs} epochs; `configs/train/demo_cpu.yaml`): *select*, the "
        "frames `fewshot select` picked for the zero-shot model; *random*, as many frames "
        "of the same survey drawn at random (the control). *colour_baseline*: a per-pixel "
        "classifier on RGB (`fewshot_seg.evaluate.colour_baseline`) fitted on exactly the "
        "same sparse labels.\n\n"
        + segmentation_markdown(rows)
        + "\n"
        + figure("mIoU against in-biome shots", plot, out)
        + figure(
            f"Confusion matrix, few-shot ({picked[1]} {picked[0]} picks, the maps' model)",
            few_shot_run / "eval" / "confusion.png",
            out,
        )
        + figure("Confusion matrix, zero-shot", zero_shot_run / "eval" / "confusion.png", out)
        + "".join(
            figure(f"Few-shot prediction: {p.stem}", p, out)
            for p in sorted((few_shot_run / "eval" / "samples").glob("*.png"))[:3]
        )
    )


def map_section(options: DemoOptions, maps: Any, out: Path) -> str:
    """The voxel-map section: both fusion rules on the popup drive and the creek crossing.

    Args:
        options: the demo's options (the drive's camera pitch, the semantic range).
        maps: the :class:`~fewshot_seg.workflows.demo_steps.DriveMaps` of the drives.
        out: the demo folder.
    """
    from fewshot_seg.mapping.map_eval_report import scores_markdown

    pitch = options.drive_options().camera_pitch_deg
    picks, shots = maps.picks
    return (
        f"The popup drive in the {NEW_BIOME} biome, segmented by the few-shot model "
        f"({shots} {picks} picks, `{maps.checkpoint.relative_to(out)}`; the forward camera, "
        f"{pitch:g}° down), fused at 0.2 m voxels"
        f"{_reach_text(options.map_options('range').semantic_range)}. Voxel IoU (%) over the "
        "ground-truth voxels the map classes (a map holds no sky: `map: false` in the "
        "ontology); hazard response = scans from the rock's first close view until half its "
        "close-seen voxels are obstacle; pre-alarm = share of the close-seen rock voxels "
        "classed obstacle before their own close view (the bush in front called obstacle); "
        "degraded = share of the voxels correct before the reverse that are wrong after the "
        "last scan.\n\n"
        + scores_markdown(maps.popup)
        + f"\nA creek crossing the trail in {NEW_BIOME}, driven through (`water` scenario), "
        "mapped by the same model (water comes from stereo, fitted with a plane):\n\n"
        + scores_markdown(maps.crossing)
        + "\nThe popup drive fused from the log's simulated segmenter (ground truth corrupted by "
        "range-dependent boundary bleeding and class confusion):\n\n"
        + scores_markdown(maps.simulated)
        + "\n"
        + figure("Top view, range fusion", out / "maps" / "popup" / "range" / "bev.png", out)
        + figure("Top view, Bayesian fusion", out / "maps" / "popup" / "bayes" / "bev.png", out)
        + figure(
            "Top view of the creek crossing, range fusion",
            out / "maps" / "water_crossing" / "range" / "bev.png",
            out,
        )
    )


def selection_section(selection: pd.DataFrame, zero_shot: Path, out: Path, *, shots: int) -> str:
    """The "What to label" section: the survey frames ``fewshot select`` picked, and why."""
    picks = "".join(
        f"| {int(r['rank'])} | {r['frame']} | {r['reason']} | {r['why']} |\n"
        for _, r in selection.iterrows()
    )
    folder = f"select/b{shots}"
    return (
        f"The {shots} frames of the survey drive worth labelling for the zero-shot model "
        f"(`{zero_shot.relative_to(out)}`, trained on {', '.join(OUT_OF_BIOME)} only), as "
        "`fewshot select` picks them (`configs/select/default.yaml`, docs/select.md), at least "
        f"2 s apart. `{folder}/annotations.xml` (CVAT 1.1) and `{folder}/images/*.json` "
        "(LabelMe) hold the model's confident prediction as polygons, ready to correct; the "
        "demo's labeller labels the frames sparsely from the ground truth instead.\n\n"
        "| rank | frame | reason | why |\n|---:|---|---|---|\n"
        + picks
        + "\n"
        + figure("The picks and their pre-annotations", out / folder / "preview.png", out)
    )


def time_section(threads: int, timings: list[tuple[str, float]]) -> str:
    """The "Time" section: seconds per stage."""
    return (
        f"On this machine, with {threads} torch thread(s) (`--threads`; 0 = timed choice):\n\n"
        "| stage | seconds |\n|---|---:|\n"
        + "".join(f"| {name} | {seconds:.0f} |\n" for name, seconds in timings)
    )


def summary_json(
    options: DemoOptions,
    composition: pd.DataFrame,
    rows: list[dict],
    *,
    maps: Any,
    timings: list[tuple[str, float]],
    threads: int,
) -> dict[str, Any]:
    """The figures of ``summary.json`` (schema in docs/synth.md)."""
    return {
        "composition": composition_summary(composition),
        "segmentation": {"new_biome": NEW_BIOME, "rows": rows},
        "map": {s.method: map_summary(s) for s in maps.popup},
        "map_model": {"picks": maps.picks[0], "shots": maps.picks[1]},
        "water_crossing_map": {s.method: map_summary(s) for s in maps.crossing},
        "simulated_segmenter_map": {s.method: map_summary(s) for s in maps.simulated},
        "seconds": {name: round(seconds, 1) for name, seconds in timings},
        "threads": threads,
        "options": {
            "images": options.images,
            "size": list(options.size),
            "epochs": options.epochs,
            "finetune_epochs": options.finetune_epochs,
            "shots": list(options.shots),
            "seed": options.seed,
            "overrides": list(options.overrides),
            "drive_camera_pitch_deg": options.drive_options().camera_pitch_deg,
            "drive_rate_hz": options.rate_hz,
            "drive_azimuth_steps": options.azimuth_steps,
            "select_config": options.select_config,
            "jobs": options.parallel_runs(),
            "semantic_range_m": options.semantic_range or None,
            "model_scale": options.model_scale,
            "refine": options.refine,
        },
    }
