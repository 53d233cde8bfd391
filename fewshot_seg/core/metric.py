"""Streaming confusion matrix and IoU with the paper's confidence rule (DESIGN section 7).

A pixel is predicted as class c when c is the argmax of the softmax AND its probability is
>= the threshold (0.5 by default). Below the threshold the pixel is *unassigned*: a false
negative of its true class and a false positive of no class. Ground truth 255 is ignored.

The confusion matrix has one extra column for unassigned pixels::

    matrix[t, p]  = labelled pixels of true class t predicted as p   (p < C)
    matrix[t, C]  = labelled pixels of true class t left unassigned

It is accumulated batch by batch with one ``bincount`` (on the batch's device), so a whole
test set never needs to be in memory; matrices of several processes add up (``merge`` or an
all-reduce of ``matrix``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from fewshot_seg.core.ontology import IGNORE_INDEX


def threshold_predictions(probs: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """Class index per pixel under the confidence rule.

    Args:
        probs: (B, C, H, W) class probabilities (softmax output).
        threshold: minimum probability of the argmax class; 0 keeps every argmax.

    Returns:
        (B, H, W) int64: the argmax class, or C where its probability is below threshold.
    """
    confidence, index = probs.max(dim=1)
    return torch.where(confidence >= threshold, index, torch.full_like(index, probs.shape[1]))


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
        threshold: float = 0.5,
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
            pred: (B, H, W) or (H, W) integers: a class index, or C / ``ignore_index`` for
                unassigned (class PNGs written by ``fewshot predict`` use 255).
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
        pred = torch.where((pred < 0) | (pred >= c), torch.full_like(pred, c), pred)
        counts = torch.bincount(target * (c + 1) + pred, minlength=c * (c + 1))
        self.matrix += counts.reshape(c, c + 1)

    def merge(self, other: ConfusionMatrix) -> None:
        """Add another accumulator's counts (e.g. from another process or data shard)."""
        self.matrix += other.matrix.to(self.matrix.device)

    def reset(self) -> None:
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
        tp, fp, fn = self._counts()
        union = tp + fp + fn
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, 100.0 * tp / union, np.nan)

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
        """The ``metrics.json`` mapping of DESIGN section 7 (nulls for empty unions)."""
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
