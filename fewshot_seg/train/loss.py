"""The training loss on sparse labels: class-weighted cross-entropy, plus a Lovász-softmax term.

The cross-entropy is ``sum_i w[y_i] * CE_i / D`` over the labelled pixels i (255 = unlabelled), and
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

``loss.lovasz_weight`` > 0 adds that multiple of the Lovász-softmax loss (Berman, Triki and
Blaschko, CVPR 2018), a convex surrogate of 1 - IoU per class, as mmsegmentation's
``LovaszLoss(loss_type='multi_class', classes='present', per_image=False)`` computes it
beside a ``CrossEntropyLoss`` in ``loss_decode`` (tests/fixtures/mmseg_lovasz). Cross-entropy
with median-frequency weights buys a rare class's recall with false positives (on the demo's
held-out survey 54 % of the obstacle pixels were found, and as many again wrongly called
obstacle); the Lovász term scores the IoU itself, so it weighs both. It is a function of the
whole micro-batch, not a sum over pixels: under DDP or gradient accumulation it is that of
each process's micro-batch, averaged (the cross-entropy stays exactly the global batch's).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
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
    *,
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


def lovasz_softmax(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The 0-d float32 Lovász-softmax loss over the labelled pixels (255 skipped).

    For each class present among the labels: the pixels' errors ``|[y = c] - p_c|``, sorted
    in decreasing order, dotted with the gradient of the Lovász extension of the Jaccard
    loss at that order; the mean over the present classes. No labelled pixel: 0, connected
    to the graph.

    Args:
        logits: (B, C, H, W) float, at the labels' size (the softmax is taken here).
        target: (B, H, W) int64 class indices, 255 = unlabelled.
    """
    classes = logits.shape[1]
    labels = target.reshape(-1)
    labelled = (labels != IGNORE_INDEX).nonzero().squeeze(1)
    if labelled.numel() == 0:
        return logits.float().sum() * 0.0
    # (C, P) over the P labelled pixels only (sparse labels: a third of the pixels or fewer),
    # one row per class, so that every class is sorted at once.
    flat = logits.float().transpose(0, 1).reshape(classes, -1)
    probs = flat.index_select(1, labelled).softmax(0)
    labels = labels.index_select(0, labelled)
    every_class = torch.arange(classes, device=labels.device).unsqueeze(1)
    foreground = (labels.unsqueeze(0) == every_class).to(torch.float32)
    errors = (foreground - probs).abs()
    order = descending_order(errors)
    errors_sorted = errors.gather(1, order)
    fg_sorted = foreground.gather(1, order)
    # The Lovász extension's gradient at this order: Jaccard loss after each prefix,
    # differenced (Berman et al., Alg. 1); union >= 1 everywhere, absent classes included.
    present = fg_sorted.sum(1, keepdim=True)
    intersection = present - fg_sorted.cumsum(1)
    union = present + (1.0 - fg_sorted).cumsum(1)
    jaccard = 1.0 - intersection / union
    grad = torch.cat([jaccard[:, :1], jaccard[:, 1:] - jaccard[:, :-1]], dim=1)
    per_class = (errors_sorted * grad).sum(1)
    return per_class[present[:, 0] > 0].mean()


def descending_order(errors: torch.Tensor) -> torch.Tensor:
    """(C, P) int64: each row's indices by decreasing error (no gradient flows through it).

    On a CPU numpy's argsort, about a third of torch's sort's time on the demo's micro-batch
    (``benchmarks/bench_loss.py``), where torch's sort was 40 % of the loss. Ties may be
    ordered otherwise than torch's; the loss is the same (the Lovász extension is
    continuous).
    """
    if errors.device.type == "cpu":
        return torch.from_numpy(np.argsort(-errors.detach().numpy(), axis=1))
    return errors.detach().argsort(dim=1, descending=True)


def training_loss(
    logits: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None,
    *,
    denominator: torch.Tensor | float | None = None,
    normalise_by: Normalisation = "class_weights",
    lovasz_weight: float = 0.0,
) -> torch.Tensor:
    """:func:`weighted_cross_entropy` + ``lovasz_weight`` * :func:`lovasz_softmax` (0-d)."""
    loss = weighted_cross_entropy(
        logits, target, weights, denominator=denominator, normalise_by=normalise_by
    )
    if lovasz_weight:
        loss = loss + lovasz_weight * lovasz_softmax(logits, target)
    return loss
