"""Small picture helpers shared by the PNGs the project writes (overlays, reports)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from fewshot_seg.core.ontology import Ontology

SWATCH = 14  # legend swatch side (pixels)


def class_swatches(ontology: Ontology) -> list[tuple[str, np.ndarray]]:
    """One (name, (SWATCH, SWATCH, 3) uint8 solid patch) legend entry per class."""
    return [
        (name, np.broadcast_to(np.asarray(colour, np.uint8), (SWATCH, SWATCH, 3)))
        for name, colour in zip(ontology.classes, ontology.colors, strict=True)
    ]


def legend_strip(
    entries: Sequence[tuple[str, np.ndarray]], width: int, item_width: int = 170
) -> np.ndarray:
    """A white strip of legend entries, as many per row as fit.

    Args:
        entries: (label, (SWATCH, SWATCH, 3) uint8 RGB patch) pairs.
        width: strip width (pixels).
        item_width: horizontal room of one entry (pixels).

    Returns:
        (H, width, 3) uint8 RGB.
    """
    row_h = 22
    per_row = max(1, width // item_width)
    rows = math.ceil(len(entries) / per_row)
    strip = np.full((rows * row_h + 6, width, 3), 255, dtype=np.uint8)
    for i, (name, patch) in enumerate(entries):
        x, y = 6 + (i % per_row) * item_width, 4 + (i // per_row) * row_h
        strip[y : y + SWATCH, x : x + SWATCH] = patch
        cv2.rectangle(strip, (x, y), (x + SWATCH, y + SWATCH), (0, 0, 0), 1)
        cv2.putText(
            strip,
            name,
            (x + SWATCH + 5, y + 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    return strip
