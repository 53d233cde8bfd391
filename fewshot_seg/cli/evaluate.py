"""`fewshot eval` and `fewshot predict`: the paper's mIoU at 0.5 confidence, and inference.

The Table-1 grid is `fewshot experiment` (cli/experiment.py), ONNX export `fewshot export`
(cli/export.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from fewshot_seg.cli.common import echo_written, parse_size, refine_option
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    from fewshot_seg.evaluate.inference import InferenceOptions

MODE_HELP = "whole: one forward per image; slide: windows averaged (mmseg slide inference)."
WINDOW_HELP = "Sliding window side, pixels [default: the checkpoint's mmseg test crop, else 512]."
STRIDE_HELP = "Sliding window stride, pixels [default: the checkpoint's, else 480]."
REFINE_HELP = (
    "none: the model's probabilities; guided: guided-filtered by the image, a window of one "
    "patch (docs/evaluation.md, Refinement)."
)
SCALE_HELP = (
    "Resize the images to WxH for the model [default: the size the checkpoint was validated "
    "at, else their own]."
)


def _inference_options(
    mode: str,
    window: int | None,
    stride: int | None,
    scale: tuple[int, int] | None,
    batch: int,
    device: str,
    refine: str = "none",
) -> InferenceOptions:
    from fewshot_seg.evaluate.inference import InferenceOptions

    options = InferenceOptions(
        mode=mode,
        window=window,
        stride=stride,
        scale=scale,
        batch=batch,
        device=device,
        refine=refine_option(refine),
    )
    options.check()
    return options


def evaluate(
    paths: list[Path] = typer.Argument(
        ..., metavar="[CHECKPOINT] DATASET", help="A checkpoint and the dataset folder."
    ),
    out: Path = typer.Option(..., "--out", help="Report folder to write."),
    predictions: Path | None = typer.Option(
        None, "--predictions", help="Folder of <id>.npy float (C,H,W) probabilities (no model)."
    ),
    threshold: float = typer.Option(0.5, help="Confidence rule: argmax counts only at p >= this."),
    split: str = typer.Option("test", help="Manifest split to score ('all' for every sample)."),
    mode: str = typer.Option("whole", help=MODE_HELP),
    window: int | None = typer.Option(None, help=WINDOW_HELP),
    stride: int | None = typer.Option(None, help=STRIDE_HELP),
    scale: str | None = typer.Option(None, metavar="WxH", help=SCALE_HELP),
    batch: int = typer.Option(1, help="Images (or windows) per forward pass."),
    refine: str = typer.Option("none", help=REFINE_HELP),
    samples: int = typer.Option(8, help="Qualitative pictures written to OUT/samples/."),
    limit: int | None = typer.Option(
        None, "--limit", metavar="N", help="Score only the first N samples of the split."
    ),
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Score a model or saved probabilities: mIoU at p >= 0.5.

    The paper's rule: argmax counts only at probability >= the threshold.

    Writes metrics.json, per_class.csv, table.md, per_image.csv, confusion.png, samples/.
    """
    from fewshot_seg.evaluate.evaluate import EvalOptions, evaluate_dataset
    from fewshot_seg.evaluate.inference import choose_scale

    size = parse_size(scale, "--scale")
    if predictions is not None:
        if len(paths) != 1:
            raise FewshotError("fewshot eval", "with --predictions give only DATASET")
        checkpoint, dataset = None, paths[0]
    else:
        if len(paths) != 2:
            raise FewshotError(
                "fewshot eval", "give CHECKPOINT DATASET, or --predictions DIR DATASET"
            )
        checkpoint, dataset = paths
    choice = choose_scale(checkpoint, size)
    options = EvalOptions(
        threshold=threshold,
        split=split,
        inference=_inference_options(mode, window, stride, choice.scale, batch, device, refine),
        samples=samples,
        limit=limit,
        overwrite=overwrite,
    )
    with progress_bar("eval", notice=choice.notice(checkpoint)) as advance:
        result = evaluate_dataset(
            dataset, out, checkpoint, predictions=predictions, options=options, progress=advance
        )
    miou = result.metrics["miou"]
    at = f"; images at {choice.text}" if checkpoint is not None else ""
    typer.echo(
        f"mIoU {'–' if miou is None else f'{miou:.2f}'} % at threshold {threshold:g} "
        f"({len(result.per_image)} samples, {result.metrics['pixels']} labelled pixels, "
        f"{100 * result.metrics['unassigned_fraction']:.1f}% unassigned{at})"
    )
    echo_written(out)


def predict(
    checkpoint: Path = typer.Argument(..., help="Model checkpoint."),
    inputs: list[Path] = typer.Argument(..., metavar="INPUT...", help="Images or folders."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    save_probs: bool = typer.Option(False, "--save-probs", help="Also write float16 <name>.npy."),
    overlay: bool = typer.Option(False, "--overlay", help="Also write <name>_overlay.png."),
    threshold: float = typer.Option(0.5, help="Pixels below this probability are written 255."),
    batch: int = typer.Option(1, "--batch", help="Images (or windows) per forward pass."),
    mode: str = typer.Option("whole", help=MODE_HELP),
    window: int | None = typer.Option(None, help=WINDOW_HELP),
    stride: int | None = typer.Option(None, help=STRIDE_HELP),
    scale: str | None = typer.Option(None, metavar="WxH", help=SCALE_HELP),
    refine: str = typer.Option("none", help=REFINE_HELP),
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps (half on CUDA)."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Segment images: class PNGs, probabilities, overlays."""
    from fewshot_seg.evaluate.inference import choose_scale
    from fewshot_seg.evaluate.predict import PredictOptions
    from fewshot_seg.evaluate.predict import predict as run_predict

    choice = choose_scale(checkpoint, parse_size(scale, "--scale"))
    options = PredictOptions(
        threshold=threshold,
        save_probs=save_probs,
        overlay=overlay,
        inference=_inference_options(mode, window, stride, choice.scale, batch, device, refine),
        overwrite=overwrite,
    )
    with progress_bar("predict", notice=choice.notice(checkpoint)) as advance:
        count = run_predict(checkpoint, inputs, out, options=options, progress=advance)
    echo_written(f"{out} ({count} images, segmented at {choice.text})")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("eval")(evaluate)
    app.command("predict")(predict)
