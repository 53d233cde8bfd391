"""`fewshot predict`: segment images with a checkpoint.

For each input image ``<name>``, the output folder gets:

- ``<name>.png``: 8-bit class indices with the confidence rule applied (255 where the
  argmax probability is below the threshold: unassigned), a palette PNG whose colours are the
  ontology's (unassigned magenta), so that it opens as a picture and reads as indices;
- ``<name>.npy`` (``--save-probs``): float16 (C, H, W) softmax probabilities, the input of
  ``fewshot eval --predictions`` and of the mapping stage;
- ``<name>_overlay.png`` (``--overlay``): class colours over the image, unassigned pixels
  hatched magenta.

Folders given as inputs are searched recursively; their images keep their relative paths.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fewshot_seg.core.atomic import atomic_directory, check_destination, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.metric import (
    CONFIDENCE_THRESHOLD,
    UNASSIGNED_VALUE,
    check_threshold,
    threshold_predictions,
)
from fewshot_seg.evaluate.inference import InferenceOptions, Predictor, prefetch

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class PredictOptions:
    """What ``fewshot predict`` writes and how it runs the model.

    Attributes:
        threshold: the confidence rule (pixels below it are written as 255).
        save_probs: also write float16 probabilities.
        overlay: also write overlay pictures.
        inference: how the model is run (batch, mode, scale, device, half).
        overwrite: replace an existing output folder.
        workers: reader and writer threads.
    """

    threshold: float = CONFIDENCE_THRESHOLD
    save_probs: bool = False
    overlay: bool = False
    inference: InferenceOptions = field(default_factory=InferenceOptions)
    overwrite: bool = False
    workers: int = 2


def collect_images(inputs: Iterable[str | os.PathLike[str]]) -> list[tuple[Path, str]]:
    """(image path, output name without suffix) for every input image.

    Files keep their stem; images found in a folder keep their path relative to it (sorted),
    so two folders with the same file names need distinct outputs: a clash is an error.
    """
    found: list[tuple[Path, str]] = []
    for raw in inputs:
        path = Path(raw)
        if path.is_dir():
            images = sorted(
                p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
            )
            if not images:
                raise FewshotError(path, "no images in this folder")
            found += [(p, p.relative_to(path).with_suffix("").as_posix()) for p in images]
        elif path.is_file():
            if path.suffix.lower() not in IMAGE_SUFFIXES:
                raise FewshotError(path, f"not an image file ({', '.join(IMAGE_SUFFIXES)})")
            found.append((path, path.stem))
        else:
            raise FewshotError(path, "no such file or folder")
    seen: dict[str, Path] = {}
    for image, name in found:
        if name in seen:
            raise FewshotError(image, f"gives the same output name {name!r} as {seen[name]}")
        seen[name] = image
    return found


def class_map(probs: torch.Tensor, threshold: float) -> np.ndarray:
    """(C, H, W) probabilities -> (H, W) uint8 class indices, 255 below ``threshold``.

    The on-disk form of the 0.5 rule: unassigned pixels are ``UNASSIGNED_VALUE`` (255).
    """
    pred = threshold_predictions(probs[None], threshold, unassigned=UNASSIGNED_VALUE)[0]
    return pred.to(torch.uint8).cpu().numpy()


def predict(
    checkpoint: str | os.PathLike[str],
    inputs: Iterable[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    *,
    options: PredictOptions | None = None,
    progress: ProgressCallback | None = None,
) -> int:
    """Segment images with a checkpoint and write the output folder ``out``.

    Args:
        checkpoint: anything :func:`fewshot_seg.model.load_model` reads.
        inputs: image files and folders (searched recursively), see :func:`collect_images`.
        out: the output folder, as in :func:`predict_images`.
        options: as in :func:`predict_images`.
        progress: as in :func:`predict_images`.

    Returns:
        the number of images segmented.
    """
    from fewshot_seg.model import load_model

    options = options or PredictOptions()
    _check(options)
    refuse_output_inside_inputs(out, [checkpoint, *inputs])
    images = collect_images(inputs)
    check_destination(out, overwrite=options.overwrite)
    model = load_model(checkpoint)
    if options.overlay and getattr(model, "ontology", None) is None:
        raise FewshotError(checkpoint, "the checkpoint names no ontology: no overlay colours")
    return predict_images(model, images, out, options=options, progress=progress)


def _check(options: PredictOptions) -> None:
    check_threshold(options.threshold)
    options.inference.check()


def predict_images(
    model: torch.nn.Module,
    images: list[tuple[Path, str]],
    out: str | os.PathLike[str],
    *,
    options: PredictOptions | None = None,
    progress: ProgressCallback | None = None,
) -> int:
    """Segment images with a loaded model and write the output folder ``out``.

    Args:
        model: a Segmenter (``model.ontology`` gives the overlay colours).
        images: (image path, output name) pairs, as :func:`collect_images` gives them.
        out: the output folder, written atomically (see the module docstring).
        options: threshold, outputs, inference.
        progress: ``progress(done, total)`` after every image.

    Returns:
        the number of images segmented.

    Raises:
        FewshotError: unreadable images, an existing ``out`` without ``overwrite``.
    """
    from fewshot_seg.evaluate.report import (
        UNASSIGNED_COLOUR,
        overlay_with_legend,
        prediction_picture,
    )
    from fewshot_seg.formats.images import read_rgb, write_label, write_palette_label, write_rgb

    options = options or PredictOptions()
    _check(options)
    out = Path(out)
    check_destination(out, overwrite=options.overwrite)
    ontology = getattr(model, "ontology", None)
    if options.overlay and ontology is None:
        raise FewshotError(out, "the model names no ontology: no overlay colours")
    predictor = Predictor(model, options.inference)
    rgbs: dict[str, np.ndarray] = {}
    palette: dict[int, tuple[int, int, int]] | None = None
    if ontology is not None:  # the class colours, unassigned magenta: a viewer shows the classes
        palette = {i: (int(c[0]), int(c[1]), int(c[2])) for i, c in enumerate(ontology.colors)}
        palette[UNASSIGNED_VALUE] = UNASSIGNED_COLOUR

    def read(item: tuple[Path, str]) -> np.ndarray:
        rgb = read_rgb(item[0])
        if options.overlay:
            rgbs[item[1]] = rgb
        return rgb

    with atomic_directory(out, overwrite=options.overwrite) as tmp:

        def write(job: tuple[str, np.ndarray, np.ndarray | None, np.ndarray | None]) -> None:
            name, pred, probs, rgb = job
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            if palette is not None:
                write_palette_label(target.with_name(target.name + ".png"), pred, palette)
            else:
                write_label(target.with_name(target.name + ".png"), pred)
            if probs is not None:
                np.save(target.with_name(target.name + ".npy"), probs)
            if rgb is not None:
                assert ontology is not None  # images are kept for --overlay, which needs one
                picture = overlay_with_legend(prediction_picture(rgb, pred, ontology), ontology)
                write_rgb(target.with_name(target.name + "_overlay.png"), picture)

        def jobs():
            for (_, name), probs in predictor.stream(images, read, options.workers):
                pred = class_map(probs, options.threshold)
                saved = probs.half().cpu().numpy() if options.save_probs else None
                yield name, pred, saved, rgbs.pop(name, None)

        # Encoding and writing run in threads too, overlapping the next forward passes.
        done = 0
        for _ in prefetch(write, jobs(), workers=options.workers):
            done += 1
            if progress is not None:
                progress(done, len(images))
    return done
