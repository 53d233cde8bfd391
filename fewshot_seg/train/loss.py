"""Class-weighted cross-entropy on sparse labels, averaged as ``loss.normalise_by`` says.

The loss is ``sum_i w[y_i] * CE_i / D`` over the labelled pixels i (255 = unlabelled), and
the denominator ``D`` is one of :data:`NORMALISATIONS`:

- ``class_weights``: the sum of the labelled pixels' class weights ``sum_i w[y_i]``: the
  class-weighted mean, as ``torch.nn.functional.cross_entropy(weight=...)`` and
  mmsegmentation >= 1.2's ``CrossEntropyLoss(class_weight=..., avg_non_ignore=True)`` compute
  it (the paper trained with mmseg; the default);
- ``labelled_pixels``: the number of labelled pixels (mmseg <= 1.1's ``avg_non_ignore=True``
  with class weights; this project before issue 28);
- ``all_pixels``: every pixel of the batch, unlabelled ones included (mmseg's default
  ``avg_non_ignore=False``): with sparse labels the loss then shrinks with the labelling
  density.

No weight is ever looked up for 255: ``F.cross_entropy`` skips ignored pixels before indexing
``weights``, and the denominators mask them first (indexing a C-long weight vector with 255 is
the bug of mmseg 1.2.2, upstream issues #3734 / #3831). A batch without labelled pixels gives
0 (still connected to the graph), not NaN.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from fewshot_seg.core.ontology import IGNORE_INDEX

Normalisation = Literal["class_weights", "labelled_pixels", "all_pixels"]
NORMALISATIONS: tuple[Normalisation, ...] = ("class_weights", "labelled_pixels", "all_pixels")


def loss_denominator(
    target: torch.Tensor, weights: torch.Tensor | None, normalise_by: Normalisation
) -> torch.Tensor:
    """The 0-d float32 ``D`` of a micro-batch's loss (see the module docstring).

    Args:
        target: (B, H, W) int64 class indices, 255 = unlabelled.
        weights: (C,) float class weights, or None for 1.
        normalise_by: one of :data:`NORMALISATIONS`.
    """
    if normalise_by == "all_pixels":
        return torch.tensor(float(target.numel()), device=target.device)
    labelled = target != IGNORE_INDEX
    if normalise_by == "labelled_pixels" or weights is None:
        return labelled.sum().to(torch.float32)
    if normalise_by != "class_weights":
        raise ValueError(f"unknown loss normalisation {normalise_by!r}")
    return weights.to(torch.float32)[target[labelled]].sum()


def weighted_cross_entropy(
    logits: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None,
    denominator: torch.Tensor | float | None = None,
    normalise_by: Normalisation = "class_weights",
) -> torch.Tensor:
    """``sum_i w[y_i] * CE_i / D`` over the labelled pixels (255 skipped).

    Args:
        logits: (B, C, H, W) float, at the labels' size.
        target: (B, H, W) int64 class indices, 255 = unlabelled.
        weights: (C,) float class weights, or None for 1.
        denominator: ``D`` (default: :func:`loss_denominator` of ``target``). Under DDP the
            training loop gives the global micro-batch's ``D`` divided by the processes, so
            that the averaged gradients are those of the global batch.
        normalise_by: how ``D`` is computed when it is not given.
    """
    if denominator is None:
        denominator = loss_denominator(target, weights, normalise_by)
    total = F.cross_entropy(
        logits.float(), target, weight=weights, ignore_index=IGNORE_INDEX, reduction="sum"
    )
    divisor = torch.as_tensor(denominator, device=total.device, dtype=torch.float32)
    # An empty batch has D = 0 and a total of 0: 0 / tiny = 0, not NaN.
    return total / divisor.clamp_min(torch.finfo(torch.float32).tiny)
