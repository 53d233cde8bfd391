"""A colour-only baseline: a per-pixel classifier on RGB, fitted on sparse labels.

What a segmenter must beat to show it uses more than colour (shape, context, texture). The
classifier is a smoothed colour histogram (a non-parametric Bayes classifier): RGB is
quantised to ``levels`` levels per channel, the labelled pixels of each class are counted
per colour cell, the counts are weighted per class (median-frequency weights, as the
segmenter's loss) and blurred over neighbouring cells (so that a colour never seen in
training still gets its neighbours' classes), and the probability of class c at a pixel is
its share of the weighted counts of the pixel's cell. Given enough pixels no per-pixel
function of RGB alone does better, so the gap to it is the segmenter's gain from context.

It is scored like any model (``fewshot eval --predictions``): its (C, H, W) probabilities
go through the project's metric at the 0.5 rule.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter

from fewshot_seg.core.ontology import IGNORE_INDEX
from fewshot_seg.formats.images import read_label, read_rgb
from fewshot_seg.train.class_weights import median_frequency_weights

if TYPE_CHECKING:
    from fewshot_seg.evaluate.evaluate import EvalOptions, EvalResult


@dataclass(frozen=True)
class ColourBaseline:
    """A fitted colour classifier.

    Attributes:
        table: (C, L, L, L) float32 class probabilities per quantised colour cell (they sum
            to 1 over C in every cell).
    """

    table: np.ndarray

    @property
    def levels(self) -> int:
        """Quantisation levels per RGB channel of the colour table."""
        return int(self.table.shape[1])

    def probabilities(self, rgb: np.ndarray) -> np.ndarray:
        """(C, H, W) float32 class probabilities of an (H, W, 3) uint8 RGB image."""
        cell = _cells(rgb, self.levels)
        return np.ascontiguousarray(self.table[:, cell[..., 0], cell[..., 1], cell[..., 2]])


def _cells(rgb: np.ndarray, levels: int) -> np.ndarray:
    """(H, W, 3) int64 colour cell of each pixel of an (H, W, 3) uint8 image."""
    return (rgb.astype(np.int64) * levels) >> 8


def fit_colour_baseline(
    pairs: Sequence[tuple[Path, Path]],
    *,
    num_classes: int,
    levels: int = 32,
    smoothing: float = 1.0,
) -> ColourBaseline:
    """Fit the classifier on (image, label) files (label 255 = unlabelled).

    Args:
        pairs: (RGB image path, label PNG path) of each training sample.
        num_classes: C; label values are < C or 255.
        levels: quantisation levels per channel (32: cells of 8 grey levels).
        smoothing: Gaussian sigma (cells) of the blur over the colour cube.

    Returns:
        The fitted :class:`ColourBaseline`.
    """
    counts = np.zeros((num_classes, levels**3), dtype=np.float64)
    presence = np.zeros(num_classes, dtype=np.int64)
    for image_path, label_path in pairs:  # one bincount per image, not per pixel
        rgb, label = read_rgb(image_path), read_label(label_path)
        keep = label != IGNORE_INDEX
        cell = _cells(rgb[keep], levels)
        flat = (cell[:, 0] * levels + cell[:, 1]) * levels + cell[:, 2]
        cls = label[keep].astype(np.int64)
        counts += np.bincount(cls * levels**3 + flat, minlength=num_classes * levels**3).reshape(
            num_classes, -1
        )
        per_class = np.bincount(cls, minlength=num_classes)[:num_classes]
        presence += (per_class > 0) * int(per_class.sum())
    weights = median_frequency_weights(counts.sum(axis=1), presence)
    cube = (counts * weights[:, None]).reshape(num_classes, levels, levels, levels)
    cube = np.stack([gaussian_filter(c, smoothing, mode="nearest") for c in cube])
    # A tiny uniform floor: a cell no class reaches gets equal (unassigned) probabilities.
    cube += 1e-9
    return ColourBaseline((cube / cube.sum(axis=0, keepdims=True)).astype(np.float32))


def evaluate_colour_baseline(
    baseline: ColourBaseline,
    dataset_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    options: EvalOptions | None = None,
) -> EvalResult:
    """Score the baseline on a dataset folder with the project's evaluation.

    Writes the baseline's probabilities of the evaluated split as ``<id>.npy`` into a
    scratch folder and runs :func:`fewshot_seg.evaluate.evaluate.evaluate_dataset` on them,
    so its report folder ``out`` is exactly a model's.

    Returns:
        The :class:`~fewshot_seg.evaluate.evaluate.EvalResult`.
    """
    from fewshot_seg.evaluate.evaluate import EvalOptions, evaluate_dataset, select_samples
    from fewshot_seg.formats.dataset import read_dataset

    options = options or EvalOptions()
    dataset = read_dataset(dataset_path)
    with tempfile.TemporaryDirectory(prefix="colour_baseline_") as scratch:
        for sample in select_samples(dataset, options.split):
            probs = baseline.probabilities(read_rgb(sample.image))
            np.save(Path(scratch) / f"{sample.id}.npy", probs.astype(np.float16))
        return evaluate_dataset(dataset_path, out, predictions=scratch, options=options)
