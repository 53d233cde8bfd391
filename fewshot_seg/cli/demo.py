"""`fewshot demo`: the whole pipeline on the built-in synthetic world."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed


def demo(ctx: typer.Context) -> None:
    """Run the whole pipeline on a synthetic world and write runs/demo/report.md."""
    not_landed("demo", "issue #7")


def register(app: typer.Typer) -> None:
    app.command("demo", context_settings=STUB_SETTINGS)(demo)
