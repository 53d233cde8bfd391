"""`fewshot eval`, `fewshot predict`, `fewshot experiment`, `fewshot export`.

The paper's mIoU at 0.5 confidence, inference, the Table-1 grid, and ONNX export.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from fewshot_seg.cli.common import echo_written, parse_size, refine_option
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    from fewshot_seg.evaluate.inference import InferenceOptions

MODE_HELP = "whole: one forward per image; slide: windows averaged (mmseg slide inference)."
WINDOW_HELP = "Sliding window side, pixels [default: the checkpoint's mmseg test crop, else 512]."
STRIDE_HELP = "Sliding window stride, pixels [default: the checkpoint's, else 480]."
REFINE_HELP = (
    "none: the model's probabilities; guided: guided-filtered by the image, a window of one "
    "patch (docs/evaluation.md, Refinement)."
)
SCALE_HELP = (
    "Resize the images to WxH for the model [default: the size the checkpoint was validated "
    "at, else their own]."
)


def _inference_options(
    mode: str,
    window: int | None,
    stride: int | None,
    scale: tuple[int, int] | None,
    batch: int,
    device: str,
    refine: str = "none",
) -> InferenceOptions:
    from fewshot_seg.evaluate.inference import InferenceOptions

    options = InferenceOptions(
        mode=mode,
        window=window,
        stride=stride,
        scale=scale,
        batch=batch,
        device=device,
        refine=refine_option(refine),
    )
    options.check()
    return options


def evaluate(
    paths: list[Path] = typer.Argument(
        ..., metavar="[CHECKPOINT] DATASET", help="A checkpoint and the dataset folder."
    ),
    out: Path = typer.Option(..., "--out", help="Report folder to write."),
    predictions: Path | None = typer.Option(
        None, "--predictions", help="Folder of <id>.npy float (C,H,W) probabilities (no model)."
    ),
    threshold: float = typer.Option(0.5, help="Confidence rule: argmax counts only at p >= this."),
    split: str = typer.Option("test", help="Manifest split to score ('all' for every sample)."),
    mode: str = typer.Option("whole", help=MODE_HELP),
    window: int | None = typer.Option(None, help=WINDOW_HELP),
    stride: int | None = typer.Option(None, help=STRIDE_HELP),
    scale: str | None = typer.Option(None, metavar="WxH", help=SCALE_HELP),
    batch: int = typer.Option(1, help="Images (or windows) per forward pass."),
    refine: str = typer.Option("none", help=REFINE_HELP),
    samples: int = typer.Option(8, help="Qualitative pictures written to OUT/samples/."),
    limit: int | None = typer.Option(
        None, "--limit", metavar="N", help="Score only the first N samples of the split."
    ),
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Score a model or saved probabilities: mIoU at p >= 0.5.

    The paper's rule: argmax counts only at probability >= the threshold.

    Writes metrics.json, per_class.csv, table.md, per_image.csv, confusion.png, samples/.
    """
    from fewshot_seg.evaluate.evaluate import EvalOptions, evaluate_dataset
    from fewshot_seg.evaluate.inference import choose_scale

    size = parse_size(scale, "--scale")
    if predictions is not None:
        if len(paths) != 1:
            raise FewshotError("fewshot eval", "with --predictions give only DATASET")
        checkpoint, dataset = None, paths[0]
    else:
        if len(paths) != 2:
            raise FewshotError(
                "fewshot eval", "give CHECKPOINT DATASET, or --predictions DIR DATASET"
            )
        checkpoint, dataset = paths
    choice = choose_scale(checkpoint, size)
    options = EvalOptions(
        threshold=threshold,
        split=split,
        inference=_inference_options(mode, window, stride, choice.scale, batch, device, refine),
        samples=samples,
        limit=limit,
        overwrite=overwrite,
    )
    with progress_bar("eval", notice=choice.notice(checkpoint)) as advance:
        result = evaluate_dataset(dataset, out, checkpoint, predictions, options, advance)
    miou = result.metrics["miou"]
    at = f"; images at {choice.text}" if checkpoint is not None else ""
    typer.echo(
        f"mIoU {'–' if miou is None else f'{miou:.2f}'} % at threshold {threshold:g} "
        f"({len(result.per_image)} samples, {result.metrics['pixels']} labelled pixels, "
        f"{100 * result.metrics['unassigned_fraction']:.1f}% unassigned{at})"
    )
    echo_written(out)


def predict(
    checkpoint: Path = typer.Argument(..., help="Model checkpoint."),
    inputs: list[Path] = typer.Argument(..., metavar="INPUT...", help="Images or folders."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    save_probs: bool = typer.Option(False, "--save-probs", help="Also write float16 <name>.npy."),
    overlay: bool = typer.Option(False, "--overlay", help="Also write <name>_overlay.png."),
    threshold: float = typer.Option(0.5, help="Pixels below this probability are written 255."),
    batch: int = typer.Option(1, "--batch", help="Images (or windows) per forward pass."),
    mode: str = typer.Option("whole", help=MODE_HELP),
    window: int | None = typer.Option(None, help=WINDOW_HELP),
    stride: int | None = typer.Option(None, help=STRIDE_HELP),
    scale: str | None = typer.Option(None, metavar="WxH", help=SCALE_HELP),
    refine: str = typer.Option("none", help=REFINE_HELP),
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps (half on CUDA)."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Segment images: class PNGs, probabilities, overlays."""
    from fewshot_seg.evaluate.inference import choose_scale
    from fewshot_seg.evaluate.predict import PredictOptions
    from fewshot_seg.evaluate.predict import predict as run_predict

    choice = choose_scale(checkpoint, parse_size(scale, "--scale"))
    options = PredictOptions(
        threshold=threshold,
        save_probs=save_probs,
        overlay=overlay,
        inference=_inference_options(mode, window, stride, choice.scale, batch, device, refine),
        overwrite=overwrite,
    )
    with progress_bar("predict", notice=choice.notice(checkpoint)) as advance:
        count = run_predict(checkpoint, inputs, out, options, advance)
    echo_written(f"{out} ({count} images, segmented at {choice.text})")


def experiment(
    config: Path | None = typer.Argument(
        None, help="Experiment YAML (configs/experiments/) or name."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Experiment folder (runs/, table1.md, ...)."
    ),
    data_root: Path = typer.Option(
        Path("."), "--data-root", help="Folder the config's relative dataset paths start from."
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Only list the runs of the grid."),
    overrides: list[str] = typer.Option(
        [],
        "--set",
        metavar="KEY=VALUE",
        help="Override a key of the experiment YAML: key.sub=value (YAML value), repeatable; "
        "experiment.yaml in --out records the result.",
    ),
    status: Path | None = typer.Option(
        None,
        "--status",
        metavar="DIR",
        help="Print which runs of the grid in DIR are done, "
        "running, failed (with the last error line) or pending, and exit.",
    ),
    launcher: str = typer.Option(
        "local",
        "--launcher",
        help="local (here, one run after another) or submitit "
        "(one cluster job per run, pip install 'fewshot-seg[slurm]').",
    ),
    slurm_partition: str | None = typer.Option(
        None, "--slurm-partition", help="SLURM partition of the jobs (submitit)."
    ),
    gpus_per_run: int = typer.Option(
        1, "--gpus-per-run", min=0, help="GPUs per run (submitit; >1 trains with DDP over them)."
    ),
    time_min: int = typer.Option(
        240,
        "--time-min",
        min=1,
        help="Time limit of each job in minutes (submitit; a pre-empted job is requeued).",
    ),
    array_parallelism: int = typer.Option(
        16, "--array-parallelism", min=1, help="Jobs of the grid running at once (submitit)."
    ),
    jobs: int = typer.Option(
        1,
        "--jobs",
        min=1,
        help="local: runs at once, each in its own process with an even share of the cores.",
    ),
    submitit_cluster: str | None = typer.Option(
        None,
        "--submitit-cluster",
        help="slurm, or local (jobs as subprocesses of this "
        "machine); default: slurm where sbatch exists, else local.",
    ),
) -> None:
    """Train + eval a grid of runs: the paper's Table 1.

    Writes Table 1 (Markdown, CSV) and a plot of mIoU against shots.

    Finished runs are kept and interrupted ones resumed: rerunning the command continues
    an interrupted grid.
    """
    from fewshot_seg.workflows.experiment import load_experiment, run_experiment
    from fewshot_seg.workflows.frame_selection_config import is_selection_experiment
    from fewshot_seg.workflows.launch import LaunchOptions, grid_status

    if status is not None:
        saved = status / "experiment.yaml"
        if not saved.is_file():
            raise FewshotError(status, "not an experiment folder (no experiment.yaml)")
        # A frame-selection experiment runs ordinary grids in its sub-folders.
        grids = [status]
        if is_selection_experiment(saved):
            grids = [p.parent for p in sorted(status.glob("*/**/experiment.yaml"))]
        for grid in grids:
            for row in grid_status(
                load_experiment(grid / "experiment.yaml", check_data=False), grid
            ):
                typer.echo(_status_line(row))
        return
    if config is None:
        raise FewshotError("CONFIG", "missing: the experiment YAML or name")
    if is_selection_experiment(config):
        _selection_experiment(config, out, dry_run, launcher, overrides)
        return
    spec = load_experiment(config, data_root, check_data=not dry_run, overrides=overrides)
    if dry_run:
        for run in spec.runs():
            typer.echo(run.name)
        return
    if out is None:
        raise FewshotError("--out", "missing: the experiment folder")
    launch = LaunchOptions(
        launcher=launcher,
        cluster=submitit_cluster,
        partition=slurm_partition,
        gpus_per_run=gpus_per_run,
        time_min=time_min,
        array_parallelism=array_parallelism,
        jobs=jobs,
    )
    from fewshot_seg.train.preemption import Preempted

    console_step = _stderr_step()
    try:
        result = run_experiment(spec, out, step=console_step, launch=launch)
    except Preempted as stopped:  # the run's state is saved: rerunning continues the grid
        print(f"stopped: {stopped}", file=sys.stderr)
        raise typer.Exit(stopped.exit_code) from None
    typer.echo(result.table_markdown, nl=False)
    echo_written(result.table_path)


def _selection_experiment(
    config: Path, out: Path | None, dry_run: bool, launcher: str, overrides: list[str]
) -> None:
    """``kind: frame_selection``: the label-efficiency experiment, here, in one process."""
    from fewshot_seg.workflows.frame_selection import (
        load_selection_experiment,
        run_selection_experiment,
    )

    experiment = load_selection_experiment(config, overrides)
    if dry_run:
        for seed in experiment.seeds:
            typer.echo(f"zero_shot_seed{seed}")
        for strategy, budget, seed in experiment.cells():
            typer.echo(f"{strategy}_b{budget}_seed{seed}")
        return
    if out is None:
        raise FewshotError("--out", "missing: the experiment folder")
    if launcher != "local":
        raise FewshotError("--launcher", f"a {config} experiment runs locally only")
    report = run_selection_experiment(experiment, out, step=_stderr_step())
    typer.echo(report.read_text(encoding="utf-8"), nl=False)
    echo_written(report)


def _status_line(row: dict) -> str:
    """One line of ``--status``: run, state, then mIoU, where it runs, or the last error."""
    detail = row.get("error") or ""
    if row["state"] == "done" and "miou" in row:
        detail = f"mIoU {row['miou']:.1f}"
    elif row["state"] == "running":
        detail = f"pid {row.get('pid')} on {row.get('host')}"
    if row.get("job") and row["state"] != "done":
        detail = f"job {row['job']}" + (f", {detail}" if detail else "")
    return f"{row['run']:<32} {row['state']:<8} {detail}".rstrip()


def _stderr_step():
    """One plain line per step of the grid, with the time since the start.

    Readable in a log file (nohup, SLURM) as on a terminal.
    """
    import time

    from rich.console import Console
    from rich.markup import escape

    from fewshot_seg.cli.progress import clock_text

    console = Console(stderr=True, highlight=False)
    start = time.monotonic()
    return lambda text: console.print(
        f"[bold]experiment[/] {escape(f'[{clock_text(time.monotonic() - start)}]')}: "
        + escape(text)
    )


def export(
    checkpoint: Path = typer.Argument(..., help="Model checkpoint."),
    onnx: Path = typer.Option(..., "--onnx", help="ONNX file to write (dynamic batch, H, W)."),
    opset: int = typer.Option(17, help="ONNX opset version."),
    check: bool = typer.Option(True, help="Compare with onnxruntime when it is installed."),
) -> None:
    """Export a checkpoint to ONNX (dynamic height/width).

    Checked against onnxruntime where installed.
    """
    from fewshot_seg.model.onnx_export import export_onnx

    result = export_onnx(checkpoint, onnx, opset=opset, check=check)
    if result.max_abs_diff is not None:
        typer.echo(
            f"onnxruntime matches torch: max |logit difference| {result.max_abs_diff:.2e} "
            f"on {', '.join(result.checked)}"
        )
    elif check:
        typer.echo("onnxruntime not installed: not checked (pip install onnxruntime)")
    for note in result.notes:
        typer.echo(f"note: {note}", err=True)
    echo_written(onnx)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("eval")(evaluate)
    app.command("predict")(predict)
    app.command("experiment")(experiment)
    app.command("export")(export)
