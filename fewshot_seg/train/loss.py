"""Class-weighted cross-entropy averaged over labelled pixels only."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fewshot_seg.core.ontology import IGNORE_INDEX


def weighted_cross_entropy(
    logits: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None,
    labelled: torch.Tensor | float | None = None,
) -> torch.Tensor:
    """``sum_i w[y_i] * CE_i / (number of labelled pixels)``.

    The mean is over labelled pixels (as mmsegmentation's ``avg_non_ignore``), not over all
    pixels: with sparse labels (most pixels 255) a mean over all pixels would shrink the loss
    and the gradients with the labelling density. No weight is ever looked up for 255:
    ``F.cross_entropy`` skips ignored pixels before indexing ``weights`` (indexing a C-long
    weight vector with 255 is the classic bug of hand-written weighted losses). A batch
    without labelled pixels gives 0 (still connected to the graph), not NaN.

    Args:
        logits: (B, C, H, W) float.
        target: (B, H, W) int64 class indices, 255 = unlabelled.
        weights: (C,) float class weights, or None for 1.
        labelled: the number to divide by (default: the labelled pixels of ``target``). Under
            DDP the training loop gives the global batch's count divided by the processes,
            so that the averaged gradients are those of the global batch.
    """
    if labelled is None:
        labelled = (target != IGNORE_INDEX).sum()
    total = F.cross_entropy(
        logits.float(), target, weight=weights, ignore_index=IGNORE_INDEX, reduction="sum"
    )
    return total / torch.as_tensor(labelled, device=total.device).clamp_min(1)
