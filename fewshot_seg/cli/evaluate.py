"""`fewshot eval`, `fewshot predict`: the paper's mIoU at 0.5 confidence, and inference."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed

ISSUE = "issue #5: evaluation and prediction"


def evaluate(ctx: typer.Context) -> None:
    """Score a checkpoint or saved probabilities: mIoU with the 0.5 confidence rule."""
    not_landed("eval", ISSUE)


def predict(ctx: typer.Context) -> None:
    """Segment images with a checkpoint: class PNGs, probabilities, overlays."""
    not_landed("predict", ISSUE)


def register(app: typer.Typer) -> None:
    app.command("eval", context_settings=STUB_SETTINGS)(evaluate)
    app.command("predict", context_settings=STUB_SETTINGS)(predict)
