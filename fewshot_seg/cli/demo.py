"""`fewshot demo`: the whole pipeline on generated data, with a report."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written


def demo(
    out: Path = typer.Option(Path("runs/demo"), help="Output folder (replaced)."),
    seed: int = typer.Option(0, help="Seed of every generated piece."),
) -> None:
    """Run the pipeline end to end on generated data.

    Writes OUT/report.md with every table and figure.
    """
    from rich.console import Console

    from fewshot_seg.demo import run_demo

    console = Console(stderr=True)
    report = run_demo(out, seed=seed, step=lambda text: console.print(f"[bold]demo:[/] {text}"))
    echo_written(report)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
