"""`fewshot synth dataset|log`: a synthetic multi-biome world with ground truth."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed

ISSUE = "issue #7: synthetic multi-biome world"

app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode=None)


@app.command("dataset", context_settings=STUB_SETTINGS)
def dataset(ctx: typer.Context) -> None:
    """Render a synthetic biome into dense and sparse dataset folders."""
    not_landed("synth dataset", ISSUE)


@app.command("log", context_settings=STUB_SETTINGS)
def log(ctx: typer.Context) -> None:
    """Simulate a drive (LiDAR, cameras, poses, semantics) as a log folder."""
    not_landed("synth log", ISSUE)
