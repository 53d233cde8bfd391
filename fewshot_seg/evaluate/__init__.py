"""Evaluation with the paper's rule: mIoU at 0.5 confidence (DESIGN section 7)."""

from fewshot_seg.evaluate.metric import ConfusionMatrix, threshold_predictions

__all__ = ["ConfusionMatrix", "threshold_predictions"]
