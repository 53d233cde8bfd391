"""`fewshot experiment`: the paper's Table-1 grid (and the label-efficiency experiment).

Runs locally or as submitit / SLURM jobs (`--launcher`); `--status` shows each cell's state.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written
from fewshot_seg.core.errors import FewshotError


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


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("experiment")(experiment)
