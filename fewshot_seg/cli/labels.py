"""`fewshot ingest`, `fewshot sparsify`, `fewshot show`: labels from labelling tools."""

from __future__ import annotations

import typer

from fewshot_seg.cli.common import STUB_SETTINGS, not_landed

ISSUE = "issue #3: sparse coarse label ingestion"


def ingest(ctx: typer.Context) -> None:
    """Ingest sparse coarse labels from CVAT, COCO, LabelMe, Label Studio or mask PNGs."""
    not_landed("ingest", ISSUE)


def sparsify(ctx: typer.Context) -> None:
    """Turn dense labels into sparse coarse ones by the paper's labelling rules."""
    not_landed("sparsify", ISSUE)


def register(app: typer.Typer) -> None:
    app.command("ingest", context_settings=STUB_SETTINGS)(ingest)
    app.command("sparsify", context_settings=STUB_SETTINGS)(sparsify)
