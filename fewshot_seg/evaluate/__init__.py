"""Scoring and using a trained model.

Inference, `fewshot eval` (mIoU at the 0.5 rule of :mod:`fewshot_seg.core.metric`), `fewshot
predict`, reports and the colour-only baseline.
"""
