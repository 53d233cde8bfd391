"""`fewshot map`, `fewshot map-eval`: LiDAR + camera logs into a semantic voxel map."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed


def map_log(ctx: typer.Context) -> None:
    """Fuse a robot log into a semantic voxel map with range-based fusion."""
    not_landed("map", "issue #6: the mapping stage")


def map_eval(ctx: typer.Context) -> None:
    """Score a voxel map against a synthetic log's ground-truth voxels."""
    not_landed("map-eval", "issue #7: synthetic world and map evaluation")


def register(app: typer.Typer) -> None:
    app.command("map", context_settings=STUB_SETTINGS)(map_log)
    app.command("map-eval", context_settings=STUB_SETTINGS)(map_eval)
