"""`fewshot ingest`, `fewshot sparsify`, `fewshot show`: labels from labelling tools."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written
from fewshot_seg.cli.progress import progress_bar

FORMAT_HELP = "cvat-xml, cvat-mask, coco, labelme, label-studio or masks."


def ingest(
    fmt: str = typer.Argument(..., metavar="FORMAT", help=FORMAT_HELP),
    export: Path = typer.Argument(
        ..., metavar="EXPORT", help="The export: file, zip, or folder of JSON / PNG."
    ),
    dst: Path = typer.Argument(..., metavar="DST", help="Dataset folder to write."),
    images: Path = typer.Option(..., "--images", help="Folder holding the labelled images."),
    ontology: str = typer.Option(..., "--ontology", help="Ontology name or YAML path."),
    label_map: Path | None = typer.Option(
        None, "--label-map", help="YAML: export label name -> ontology class or 'ignore'."
    ),
    biome: str = typer.Option("", "--biome", help="Biome column of every sample."),
    stroke_width: float = typer.Option(
        5.0, "--stroke-width", help="Width of lines and points (scribbles), pixels."
    ),
    background: str = typer.Option(
        "ignore", "--background", help="cvat-mask: 'ignore' (255) or the class it becomes."
    ),
    colors: Path | None = typer.Option(
        None, "--colors", help="masks: colour table YAML (default: the ontology's colours)."
    ),
    skip_unknown: bool = typer.Option(
        False,
        "--skip-unknown",
        help="Skip export elements no reader understands (counted in the summary) "
        "instead of failing.",
    ),
    split: list[str] = typer.Option(
        [],
        "--split",
        help="SPLIT (train, val, test) for every sample, or SUBSET=SPLIT for one CVAT "
        "project subset; repeatable.",
    ),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Ingest labels from CVAT, COCO, LabelMe, Label Studio, PNGs.

    Writes a dataset folder whose unlabelled pixels are 255, and prints one summary line:
    images written, shapes read and elements skipped, per kind.
    """
    from fewshot_seg.labels.ingest import IngestOptions, ingest_export

    options = IngestOptions(
        label_map=label_map,
        biome=biome,
        stroke_width=stroke_width,
        background=background,
        colours=colors,
        overwrite=overwrite,
        skip_unknown=skip_unknown,
        splits=tuple(split),
    )
    with progress_bar("ingest") as advance:
        summary = ingest_export(
            fmt, export, dst, images=images, ontology=ontology, options=options, progress=advance
        )
    echo_written(f"{dst}: {summary.line()}")


def sparsify(
    dense: Path = typer.Argument(..., metavar="DENSE", help="Dense dataset folder."),
    dst: Path = typer.Argument(..., metavar="DST", help="Sparse dataset folder to write."),
    max_labeled: float = typer.Option(0.30, help="Most share of each image's pixels labelled."),
    margin: int = typer.Option(2, help="No label within this many pixels of a class boundary."),
    seed: int = typer.Option(0, help="Seed of the brush placement."),
    workers: int = typer.Option(0, help="Processes (0 = every core)."),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Dense labels to sparse coarse ones (the paper's rules)."""
    from fewshot_seg.labels.sparsify import SparsifyOptions, sparsify_dataset

    options = SparsifyOptions(max_labeled=max_labeled, margin=margin, seed=seed, workers=workers)
    with progress_bar("sparsify") as advance:
        count = sparsify_dataset(dense, dst, options, overwrite=overwrite, progress=advance)
    echo_written(f"{dst} ({count} samples)")


def show(
    dataset: Path = typer.Argument(..., metavar="DATASET", help="Dataset folder."),
    out: Path = typer.Option(..., "--out", help="Folder to write the overlays into."),
    n: int = typer.Option(16, "--n", help="Number of samples (spread over the manifest)."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Label overlays and a contact sheet, to check by eye."""
    from fewshot_seg.labels.show import show_dataset

    with progress_bar("show") as advance:
        count = show_dataset(dataset, out, n, overwrite=overwrite, progress=advance)
    echo_written(f"{out} ({count} overlays, contact_sheet.png)")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("ingest")(ingest)
    app.command("sparsify")(sparsify)
    app.command("show")(show)
