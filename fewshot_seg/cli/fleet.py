"""The options and the run of a fleet (many logs) shared by `fewshot map` and `fewshot select`.

See ``fewshot_seg.workflows.fleet`` (the folder it writes) and ``docs/mapping.md`` ("A fleet's
logs").
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from fewshot_seg.cli.common import echo_written
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:  # imported where used: the CLI starts without the launcher
    from fewshot_seg.workflows.launch import LaunchOptions

STATUS = typer.Option(
    None,
    "--status",
    metavar="DIR",
    help="Print which logs of the fleet in DIR are done, running, failed (with the last "
    "error line) or pending, and exit.",
)
LAUNCHER = typer.Option(
    "local",
    "--launcher",
    help="Many logs: local (here, --jobs at a time) or submitit (one cluster job per log, "
    "pip install 'fewshot-seg[slurm]').",
)
JOBS = typer.Option(1, "--jobs", min=1, help="local: logs at once, each in its own process.")
PARTITION = typer.Option(None, "--slurm-partition", help="SLURM partition (submitit).")
CPUS = typer.Option(2, "--cpus-per-run", min=1, help="CPU cores of each log's job (submitit).")
GPUS = typer.Option(0, "--gpus-per-run", min=0, help="GPUs of each log's job (submitit).")
TIME_MIN = typer.Option(60, "--time-min", min=1, help="Each job's limit, minutes (submitit).")
PARALLELISM = typer.Option(
    16, "--array-parallelism", min=1, help="Logs' jobs running at once (submitit)."
)
CLUSTER = typer.Option(
    None,
    "--submitit-cluster",
    help="slurm, or local (subprocesses here); default: slurm where sbatch exists, else local.",
)


def launch_options(
    *,
    launcher: str,
    jobs: int,
    partition: str | None,
    cpus: int,
    gpus: int,
    time_min: int,
    parallelism: int,
    cluster: str | None,
) -> LaunchOptions:
    """The fleet options of a command line as the experiment launcher's options, checked."""
    from fewshot_seg.workflows.launch import LaunchOptions

    options = LaunchOptions(
        launcher=launcher,
        cluster=cluster,
        partition=partition,
        gpus_per_run=gpus,
        cpus_per_run=cpus,
        time_min=time_min,
        array_parallelism=parallelism,
        jobs=jobs,
    )
    options.check()
    return options


def print_status(folder: Path) -> None:
    """``--status DIR``: one line per log."""
    from fewshot_seg.workflows.fleet import fleet_status, status_line

    for row in fleet_status(folder):
        typer.echo(status_line(row))


def run_fleet_command(
    command: str,
    patterns: list[Path],
    out: Path,
    function: Callable[..., Any],
    args: tuple[Any, ...],
    launch: LaunchOptions,
    *,
    overwrite: bool,
    record: dict[str, Any],
) -> None:
    """Run ``command`` over the logs of ``patterns`` into ``out``; exit 1 if any log failed."""
    from fewshot_seg.workflows.fleet import expand_logs, run_fleet

    logs = expand_logs(patterns)
    if out.resolve() in {p.resolve() for p in logs.values()}:
        raise FewshotError(out, "is one of the logs: give another --out")

    def step(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    failures = run_fleet(
        command,
        logs,
        out,
        function=function,
        args=args,
        launch=launch,
        step=step,
        overwrite=overwrite,
        record=record,
    )
    for name, error in failures:
        typer.echo(f"error: {out / name}: {error}", err=True)
    if failures:
        raise typer.Exit(1)
    echo_written(f"{out} ({len(logs)} logs)")


def is_fleet(patterns: list[Path], launch: LaunchOptions) -> bool:
    """Several logs, a glob pattern, or a launcher asked for: the fleet's run."""
    from fewshot_seg.workflows.fleet import is_fleet as fleet_inputs

    return fleet_inputs(patterns, launch)
