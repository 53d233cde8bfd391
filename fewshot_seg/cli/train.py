"""`fewshot train`: class-weighted cross-entropy fine-tuning of Segmenter."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed


def train(ctx: typer.Context) -> None:
    """Fine-tune Segmenter on sparse labels (few-shot compositions, torchrun multi-GPU)."""
    not_landed("train", "issue #4: Segmenter model and training")


def register(app: typer.Typer) -> None:
    app.command("train", context_settings=STUB_SETTINGS)(train)
