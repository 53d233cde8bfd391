"""The paper's 0.5 rule, and a streaming confusion matrix and IoU under it.

See ``docs/evaluation.md`` ("The 0.5 rule"). A pixel is predicted as class c when c is the
argmax of the softmax AND its probability is >= the threshold (:data:`CONFIDENCE_THRESHOLD`,
0.5). Below the threshold the pixel is *unassigned*: a false negative of its true class and
a false positive of no class. Ground truth 255 is ignored.

This module is the one place of the rule and of the unassigned sentinel: in memory an
unassigned pixel is class index C (:func:`unassigned_index`, one past the last class, so
a confusion matrix counts it in one extra column); in the class PNGs of ``fewshot predict``
and the pre-annotation class maps it is :data:`UNASSIGNED_VALUE` (255, the label PNGs'
"unlabelled": a PNG has a fixed 0..255 range whatever C is).

The confusion matrix has one extra column for unassigned pixels::

    matrix[t, p]  = labelled pixels of true class t predicted as p   (p < C)
    matrix[t, C]  = labelled pixels of true class t left unassigned

It is accumulated batch by batch with one ``bincount`` (on the batch's device), so a whole
test set never needs to be in memory; matrices of several processes add up (``merge`` or an
all-reduce of ``matrix``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np
import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.iou import iou_percent
from fewshot_seg.core.ontology import IGNORE_INDEX

#: The paper's confidence rule: the argmax class is kept when its probability is >= this.
CONFIDENCE_THRESHOLD = 0.5
#: Unassigned pixels in 8-bit class maps on disk (and in the pre-annotation class maps).
UNASSIGNED_VALUE = IGNORE_INDEX

_Array = TypeVar("_Array", np.ndarray, torch.Tensor)


def check_threshold(threshold: float) -> None:
    """Raise :class:`FewshotError` naming ``--threshold`` unless it is a probability (0..1)."""
    if not 0.0 <= threshold <= 1.0:
        raise FewshotError("--threshold", f"must be within 0..1, got {threshold}")


def unassigned_index(num_classes: int) -> int:
    """In-memory class index of unassigned pixels: C, one past the last class."""
    return int(num_classes)


def is_unassigned(pred: _Array, num_classes: int) -> _Array:
    """Where a class map holds no class: any value outside 0..C-1.

    Args:
        pred: integer class map (numpy array or torch tensor, any shape), with unassigned
            pixels as C (in memory) or 255 (on disk).
        num_classes: C.

    Returns:
        bool array / tensor of ``pred``'s shape.
    """
    return (pred < 0) | (pred >= num_classes)


def confident_argmax(
    probs: torch.Tensor, threshold: float = CONFIDENCE_THRESHOLD
) -> tuple[torch.Tensor, torch.Tensor]:
    """The argmax class per pixel and whether the 0.5 rule keeps it.

    Args:
        probs: (B, C, H, W) class probabilities (softmax output).
        threshold: minimum probability of the argmax class; 0 keeps every argmax.

    Returns:
        ``(index, confident)``: (B, H, W) int64 argmax class and (B, H, W) bool, true where
        its probability is >= ``threshold``.
    """
    confidence, index = probs.max(dim=1)
    return index, confidence >= threshold


def threshold_predictions(
    probs: torch.Tensor,
    threshold: float = CONFIDENCE_THRESHOLD,
    unassigned: int | None = None,
) -> torch.Tensor:
    """Class index per pixel under the confidence rule.

    Args:
        probs: (B, C, H, W) class probabilities (softmax output).
        threshold: minimum probability of the argmax class; 0 keeps every argmax.
        unassigned: the value of unassigned pixels; None = :func:`unassigned_index` (C), the
            in-memory sentinel; :data:`UNASSIGNED_VALUE` (255) for class maps written to disk.

    Returns:
        (B, H, W) int64: the argmax class, or ``unassigned`` where its probability is below
        threshold.
    """
    index, confident = confident_argmax(probs, threshold)
    sentinel = unassigned_index(probs.shape[1]) if unassigned is None else int(unassigned)
    return torch.where(confident, index, torch.full_like(index, sentinel))


class ConfusionMatrix:
    """Accumulates a (C, C + 1) confusion matrix; gives IoU, mIoU and the unassigned share.

    Args:
        num_classes: C, the number of ontology classes.
        threshold: the paper's confidence rule (0.5); 0 gives plain argmax.
        ignore_index: ground-truth value excluded from every count.
        device: where the counts live (the device of the predictions is best).
    """

    def __init__(
        self,
        num_classes: int,
        threshold: float = CONFIDENCE_THRESHOLD,
        ignore_index: int = IGNORE_INDEX,
        device: str | torch.device = "cpu",
    ) -> None:
        self.num_classes = int(num_classes)
        self.threshold = float(threshold)
        self.ignore_index = int(ignore_index)
        self.matrix = torch.zeros(
            (self.num_classes, self.num_classes + 1), dtype=torch.int64, device=device
        )

    def update(self, probs: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch of probabilities.

        Args:
            probs: (B, C, H, W) float probabilities (apply softmax to logits first, or use
                :meth:`update_logits`).
            target: (B, H, W) integer ground truth, ``ignore_index`` for unlabelled pixels.
        """
        if probs.ndim != 4 or probs.shape[1] != self.num_classes:
            raise ValueError(f"probs must be (B, {self.num_classes}, H, W), got {probs.shape}")
        self.update_predictions(threshold_predictions(probs, self.threshold), target)

    def update_logits(self, logits: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch of (B, C, H, W) logits (softmax over the class axis is applied)."""
        self.update(torch.softmax(logits.float(), dim=1), target)

    def update_predictions(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        """Add already thresholded predictions.

        Args:
            pred: (B, H, W) or (H, W) integers: a class index, or any value outside 0..C-1
                for unassigned (C in memory, :data:`UNASSIGNED_VALUE` in class PNGs).
            target: same shape, ground truth with ``ignore_index`` for unlabelled pixels.
        """
        if pred.shape != target.shape:
            raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} differ")
        c = self.num_classes
        pred = pred.to(self.matrix.device, torch.int64).reshape(-1)
        target = target.to(self.matrix.device, torch.int64).reshape(-1)
        keep = target != self.ignore_index
        pred, target = pred[keep], target[keep]
        if target.numel() and (target.min() < 0 or target.max() >= c):
            raise ValueError(f"ground truth values outside 0..{c - 1} and {self.ignore_index}")
        pred = torch.where(is_unassigned(pred, c), torch.full_like(pred, unassigned_index(c)), pred)
        counts = torch.bincount(target * (c + 1) + pred, minlength=c * (c + 1))
        self.matrix += counts.reshape(c, c + 1)

    def merge(self, other: ConfusionMatrix) -> None:
        """Add another accumulator's counts (e.g. from another process or data shard)."""
        self.matrix += other.matrix.to(self.matrix.device)

    def reset(self) -> None:
        """Zero the counts."""
        self.matrix.zero_()

    # ------------------------------------------------------------------ results

    def _counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = self.matrix.cpu().numpy().astype(np.float64)
        tp = np.diag(m[:, : self.num_classes])
        fp = m[:, : self.num_classes].sum(axis=0) - tp  # the unassigned column is no one's FP
        fn = m.sum(axis=1) - tp  # unassigned pixels are FNs of their true class
        return tp, fp, fn

    @property
    def pixels(self) -> int:
        """Labelled pixels counted so far."""
        return int(self.matrix.sum().item())

    def iou(self) -> np.ndarray:
        """(C,) float64 IoU in percent; NaN for a class with empty union (TP + FP + FN = 0)."""
        return iou_percent(*self._counts())[0]

    def miou(self) -> float:
        """Mean IoU in percent over the classes with a non-empty union (NaN if none)."""
        iou = self.iou()
        valid = ~np.isnan(iou)
        return float(iou[valid].mean()) if valid.any() else float("nan")

    def unassigned_fraction(self) -> float:
        """Share of labelled pixels below the threshold (0 when nothing was counted)."""
        total = self.pixels
        return float(self.matrix[:, self.num_classes].sum().item()) / total if total else 0.0

    def to_dict(self, classes: Sequence[str], ontology: str) -> dict[str, Any]:
        """The ``metrics.json`` mapping of ``docs/evaluation.md`` (nulls for empty unions)."""
        if len(classes) != self.num_classes:
            raise ValueError(f"{len(classes)} class names for {self.num_classes} classes")
        iou = self.iou()
        miou = self.miou()
        return {
            "ontology": ontology,
            "threshold": self.threshold,
            "classes": list(classes),
            "iou": {
                name: (None if np.isnan(v) else float(v))
                for name, v in zip(classes, iou, strict=True)
            },
            "miou": None if np.isnan(miou) else miou,
            "pixels": self.pixels,
            "unassigned_fraction": self.unassigned_fraction(),
        }
