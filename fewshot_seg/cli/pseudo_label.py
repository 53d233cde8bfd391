"""`fewshot pseudo-label`: a model's confident predictions as a dataset (self-training)."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written, parse_size
from fewshot_seg.cli.progress import progress_bar


def pseudo_label(
    checkpoint: Path = typer.Argument(..., help="Model checkpoint."),
    dataset: Path = typer.Argument(..., help="Dataset folder whose images are labelled."),
    out: Path = typer.Option(..., "--out", help="The new dataset folder."),
    threshold: float = typer.Option(
        0.9, help="A pixel gets the model's class at or above this probability, else 255."
    ),
    exclude: list[Path] = typer.Option(
        [],
        "--exclude",
        metavar="DATASET",
        help="Leave out the samples of this dataset (e.g. the frames labelled by hand); "
        "repeatable.",
    ),  # fmt: skip
    batch: int = typer.Option(1, "--batch", help="Images per forward pass."),
    scale: str | None = typer.Option(
        None,
        metavar="WxH",
        help="Resize the images to WxH for the model [default: the size the checkpoint was "
        "validated at, else their own].",
    ),  # fmt: skip
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps (half on CUDA)."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Label a dataset's images with a model's confident predictions (self-training)."""
    from fewshot_seg.evaluate.inference import InferenceOptions, choose_scale
    from fewshot_seg.evaluate.pseudo_label import (
        PseudoLabelOptions,
        excluded_ids,
        pseudo_label_dataset,
    )

    choice = choose_scale(checkpoint, parse_size(scale, "--scale"))
    options = PseudoLabelOptions(
        threshold=threshold,
        exclude=excluded_ids(exclude),
        inference=InferenceOptions(scale=choice.scale, batch=batch, device=device),
        overwrite=overwrite,
    )
    with progress_bar("pseudo-label", notice=choice.notice(checkpoint)) as advance:
        result = pseudo_label_dataset(checkpoint, dataset, out, options=options, progress=advance)
    echo_written(
        f"{out} ({result.images} images, {result.excluded} excluded, "
        f"{100 * result.labelled_fraction:.1f}% of the pixels labelled at {threshold})"
    )


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("pseudo-label")(pseudo_label)
