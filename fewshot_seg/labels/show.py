"""`fewshot show`: overlays of labels on their images, and a contact sheet.

To check labels by eye.

Each overlay is the image with every labelled pixel blended with its class colour and the
outline of each labelled region drawn in full colour; unlabelled pixels are left clear (the
image as it is), so what was not labelled is as visible as what was. The class legend is
under it: the top-left (H, W) block of ``<id>.png`` is the overlay, pixel for pixel on the
image, and a narrow image is padded white on its right for the legend.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from fewshot_seg.core.atomic import atomic_directory, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.figures import SWATCH, class_swatches, legend_strip
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology
from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import write_rgb

ProgressCallback = Callable[[int, int], None]
CONTACT_SHEET = "contact_sheet.png"

#: The narrowest legend under an overlay (two entries a row), pixels.
MIN_LEGEND_WIDTH = 340


def overlay(
    rgb: np.ndarray, label: np.ndarray, *, ontology: Ontology, alpha: float = 0.5
) -> np.ndarray:
    """Label colours over an image.

    Args:
        rgb: (H, W, 3) uint8 image.
        label: (H, W) uint8 class indices, 255 unlabelled.
        ontology: gives the class colours.
        alpha: opacity of the colour over labelled pixels (0..1).

    Returns:
        (H, W, 3) uint8; unlabelled pixels equal ``rgb``.
    """
    colours = np.zeros((256, 3), dtype=np.float32)
    colours[: ontology.num_classes] = ontology.colors
    labelled = label != IGNORE_INDEX
    out = rgb.astype(np.float32)
    out[labelled] = (1 - alpha) * out[labelled] + alpha * colours[label[labelled]]
    # Region outlines: labelled pixels with a differently labelled 4-neighbour.
    edge = np.zeros_like(labelled)
    edge[1:] |= label[1:] != label[:-1]
    edge[:-1] |= label[:-1] != label[1:]
    edge[:, 1:] |= label[:, 1:] != label[:, :-1]
    edge[:, :-1] |= label[:, :-1] != label[:, 1:]
    edge &= labelled
    out[edge] = colours[label[edge]]
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def overlay_with_legend(picture: np.ndarray, ontology: Ontology) -> np.ndarray:
    """An overlay (H, W, 3) with the legend of its class colours under it.

    The top-left (H, W) block is the overlay itself; an image narrower than
    :data:`MIN_LEGEND_WIDTH` is padded white on its right so that the legend stays readable.
    """
    height, width = picture.shape[:2]
    clear = np.full((SWATCH, SWATCH, 3), 255, dtype=np.uint8)
    entries = [*class_swatches(ontology), ("unlabelled: image left clear", clear)]
    strip = legend_strip(entries, max(width, MIN_LEGEND_WIDTH))
    canvas = np.full((height + strip.shape[0], strip.shape[1], 3), 255, dtype=np.uint8)
    canvas[:height, :width] = picture
    canvas[height:] = strip
    return canvas


def contact_sheet(
    tiles: list[tuple[str, np.ndarray]], ontology: Ontology, tile_width: int = 320
) -> np.ndarray:
    """A grid of thumbnails with their sample ids, and a class colour legend below.

    Args:
        tiles: (caption, (H, W, 3) uint8 RGB) pairs.
        ontology: for the legend.
        tile_width: thumbnail width in pixels.

    Returns:
        (H', W', 3) uint8 RGB sheet.
    """
    columns = max(1, math.ceil(math.sqrt(len(tiles))))
    rows = math.ceil(len(tiles) / columns)
    tile_height = max(1, max(round(img.shape[0] * tile_width / img.shape[1]) for _, img in tiles))
    caption_h = 18
    sheet = np.full((rows * (tile_height + caption_h), columns * tile_width, 3), 255, np.uint8)
    for i, (caption, img) in enumerate(tiles):
        h = max(1, round(img.shape[0] * tile_width / img.shape[1]))
        thumb = cv2.resize(img, (tile_width, h), interpolation=cv2.INTER_AREA)
        y, x = (i // columns) * (tile_height + caption_h), (i % columns) * tile_width
        sheet[y : y + h, x : x + tile_width] = thumb
        cv2.putText(
            sheet,
            caption[:40],
            (x + 4, y + tile_height + 13),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    return np.concatenate([sheet, legend_strip(class_swatches(ontology), sheet.shape[1])], axis=0)


def show_dataset(
    dataset: str | os.PathLike[str],
    out: str | os.PathLike[str],
    n: int = 16,
    *,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> int:
    """Write overlays of ``n`` labelled samples and a contact sheet.

    ``out/<id>.png`` for samples spread evenly over the manifest, and ``out/contact_sheet.png``.

    Returns:
        The number of overlays written.

    Raises:
        FewshotError: ``n`` < 1, a dataset without labelled samples, unreadable files, an
            image and label of different sizes.
    """
    if n < 1:
        raise FewshotError("--n", f"must be >= 1, got {n}")
    refuse_output_inside_inputs(out, [dataset])
    data = read_dataset(dataset)
    samples = [s for s in data.samples() if s.label is not None]
    if not samples:
        raise FewshotError(dataset, "no labelled samples to show")
    picks = np.unique(np.linspace(0, len(samples) - 1, min(n, len(samples))).round().astype(int))
    tiles = []
    with atomic_directory(out, overwrite=overwrite) as root:
        for done, i in enumerate(picks, 1):
            sample = samples[int(i)]
            rgb, label = data.read_pair(sample)
            picture = overlay(rgb, label, ontology=data.ontology)
            write_rgb(Path(root) / f"{sample.id}.png", overlay_with_legend(picture, data.ontology))
            share = float((label != IGNORE_INDEX).mean()) * 100
            tiles.append((f"{sample.id} ({share:.0f}% labelled)", picture))
            if progress:
                progress(done, len(picks))
        write_rgb(Path(root) / CONTACT_SHEET, contact_sheet(tiles, data.ontology))
    return len(picks)
