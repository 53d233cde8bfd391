"""Intersection over union from per-class counts: the one IoU of the project.

Every score that reports an IoU (``fewshot eval``'s :class:`~fewshot_seg.core.metric.
ConfusionMatrix` over pixels, ``fewshot map-eval`` over voxels) computes it here, in numpy
only, so that a map score needs no torch.
"""

from __future__ import annotations

import numpy as np


def iou_percent(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-class IoU in percent from true positives, false positives and false negatives.

    Args:
        tp: (C,) true positives of each class (any numeric dtype).
        fp: (C,) false positives.
        fn: (C,) false negatives.

    Returns:
        ``(iou, union)``: (C,) float64 IoU in percent, NaN where the union TP + FP + FN is
        empty, and (C,) the unions in the counts' dtype.
    """
    union = tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, 100.0 * tp / union, np.nan)
    return iou, union


def label_iou(
    pred: np.ndarray, truth: np.ndarray, num_classes: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-class IoU of predicted against true class labels (voxels, points, pixels).

    Args:
        pred: (N,) int predicted class, -1 (or any value outside 0..C-1) for none: a false
            negative of its true class and no one's false positive.
        truth: (N,) int true class, 0..C-1.
        num_classes: C.

    Returns:
        ``(iou, union)`` of :func:`iou_percent`, the unions as int64.
    """
    pred = np.asarray(pred, dtype=np.int64)
    truth = np.asarray(truth, dtype=np.int64)
    assigned = (pred >= 0) & (pred < num_classes)
    tp = np.bincount(truth[assigned & (pred == truth)], minlength=num_classes)[:num_classes]
    true_count = np.bincount(truth, minlength=num_classes)[:num_classes]
    pred_count = np.bincount(pred[assigned], minlength=num_classes)[:num_classes]
    return iou_percent(tp, pred_count - tp, true_count - tp)
