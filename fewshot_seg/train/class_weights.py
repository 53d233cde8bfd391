"""Class weights for the cross-entropy, from the labelled-pixel frequencies of the training set.

Median-frequency balancing (Eigen & Fergus, 2015): ``freq_c = pixels of c / labelled pixels of
the images in which c occurs`` and ``weight_c = median(freq) / freq_c`` over the classes that
occur. With sparse labels only labelled pixels count (255 is neither a class nor a pixel of
the image's total). Classes absent from the training labels get weight 0: no pixel carries
them, so the weight never enters the loss.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.dataset import check_label_fits_image, check_label_values
from fewshot_seg.formats.images import image_size, read_label


def label_statistics(
    label_paths: Sequence[Path],
    num_classes: int,
    image_paths: Sequence[Path] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Labelled-pixel counts of the training labels, each label checked as it is read.

    Args:
        label_paths: the label PNGs.
        num_classes: values must be < num_classes or 255.
        image_paths: the images of the labels, in the same order: each label must have its
            image's size (read from the image header, the pixels are not decoded).

    Returns:
        counts: (C,) int64 pixels of each class over all labels.
        presence: (C,) int64 labelled pixels of the images in which each class occurs.

    Raises:
        FewshotError: an unreadable or non 8-bit label, a value that is no class, a label
            whose size is not its image's.
    """
    counts = np.zeros(num_classes, dtype=np.int64)
    presence = np.zeros(num_classes, dtype=np.int64)
    for position, path in enumerate(label_paths):
        label = read_label(path)
        if label.dtype != np.uint8:
            raise FewshotError(path, "label PNG must be 8-bit")
        check_label_values(label, num_classes, path)
        if image_paths is not None:
            width, height = image_size(image_paths[position])
            # A zero-copy stand-in of the image's shape: the header is all that is read.
            check_label_fits_image(label, np.broadcast_to(np.uint8(0), (height, width, 3)), path)
        per_image = np.bincount(label.ravel(), minlength=256)[:num_classes]
        counts += per_image
        presence += (per_image > 0) * per_image.sum()
    return counts, presence


def median_frequency_weights(counts: np.ndarray, presence: np.ndarray) -> np.ndarray:
    """(C,) float64 median-frequency weights from :func:`label_statistics` (0 for absent)."""
    counts = np.asarray(counts, dtype=np.float64)
    presence = np.asarray(presence, dtype=np.float64)
    present = counts > 0
    if not present.any():
        raise ValueError("no labelled pixels")
    freq = np.zeros_like(counts)
    freq[present] = counts[present] / presence[present]
    weights = np.zeros_like(counts)
    weights[present] = np.median(freq[present]) / freq[present]
    return weights


def resolve_class_weights(
    spec: Any, *, ontology: Ontology, counts: np.ndarray, presence: np.ndarray
) -> np.ndarray:
    """The (C,) float64 weights a config asks for.

    Args:
        spec: ``median_frequency``, ``none`` (all 1), a list of C weights, or a mapping
            ``{class name: weight}`` (classes not named get 1).
        ontology: names the classes.
        counts: (C,) labelled pixels per class, from :func:`label_statistics`.
        presence: (C,) pixels of the images holding each class, from
            :func:`label_statistics`.
    """
    n = ontology.num_classes
    if spec == "median_frequency":
        if counts.sum() == 0:
            raise FewshotError("loss.class_weights", "the training labels have no labelled pixel")
        return median_frequency_weights(counts, presence)
    if spec == "none":
        return np.ones(n)
    if isinstance(spec, list):
        if len(spec) != n:
            raise FewshotError(
                "loss.class_weights",
                f"{len(spec)} weights for {n} classes ({', '.join(ontology.classes)})",
            )
        return np.asarray(spec, dtype=np.float64)
    if isinstance(spec, dict):
        weights = np.ones(n)
        for name, value in spec.items():
            weights[ontology.index(name)] = float(value)
        return weights
    raise FewshotError("loss.class_weights", f"unknown class weights {spec!r}")


def class_weights_json(
    weights: np.ndarray, ontology: Ontology, counts: np.ndarray, *, method: Any
) -> str:
    """``class_weights.json`` of a run: method, per-class weight and labelled-pixel count."""
    document = {
        "method": method if isinstance(method, str) else "explicit",
        "ontology": ontology.name,
        "classes": list(ontology.classes),
        "weights": {c: float(w) for c, w in zip(ontology.classes, weights, strict=True)},
        "pixels": {c: int(n) for c, n in zip(ontology.classes, counts, strict=True)},
    }
    return json.dumps(document, indent=2) + "\n"
