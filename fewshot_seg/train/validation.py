"""Validation during training: the validation split's mIoU after an epoch.

Every ``validation.interval``-th epoch and the last are validated (:func:`validates`); the
other epochs' rows of ``metrics.csv`` leave the validation columns empty.

Each process scores its share of the validation images (whole images, one at a time, at the
0.5 rule of docs/evaluation.md) and the confusion matrices are summed over processes; the
epoch's row of ``metrics.csv`` (docs/training.md) is built from the sum.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.model.segmenter import Segmenter
from fewshot_seg.train.config import TrainConfig
from fewshot_seg.train.data import SegmentationSamples, normalise_batch, pad_collate
from fewshot_seg.train.distributed import Distributed


def amp_dtype(config: TrainConfig, device: torch.device) -> torch.dtype | None:
    """The mixed-precision dtype (bfloat16 where supported, else float16), None off CUDA."""
    if device.type != "cuda" or config.amp is False:
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    """Autocast to ``dtype`` on ``device`` (no-op for None)."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


@torch.no_grad()
def validate(
    model: Segmenter,
    dataset: SegmentationSamples,
    indices: list[int],
    *,
    threshold: float,
    device: torch.device,
    amp: torch.dtype | None,
) -> ConfusionMatrix:
    """Confusion of the samples ``indices`` (whole images, one at a time).

    Args:
        model: the Segmenter (its ``config`` gives the normalisation).
        dataset: the validation samples.
        indices: which of them this process scores.
        threshold: the confidence rule (pixels below it count as unassigned).
        device: where the model runs.
        amp: autocast dtype (None: full precision).
    """
    matrix = ConfusionMatrix(dataset.num_classes, threshold=threshold, device=device)
    was_training = model.training
    model.eval()
    for index in indices:
        images, labels, sizes = pad_collate([dataset[index]])
        x = normalise_batch(images.to(device), sizes, mean=model.config.mean, std=model.config.std)
        with autocast(device, amp):
            logits = model(x)
        matrix.update_logits(logits.float(), labels.to(device).long())
    model.train(was_training)
    return matrix


@dataclass
class EpochScore:
    """The validation of one epoch, summed over processes.

    Attributes:
        matrix: the confusion matrix.
        has_val: whether there were labelled validation pixels.
        miou: the mIoU (NaN without validation).
        validated: whether the epoch was validated at all (``validation.interval``).
    """

    matrix: ConfusionMatrix
    has_val: bool
    miou: float
    validated: bool = True

    def improves(self, best: float | None) -> bool:
        """Whether this epoch's checkpoint is the new best.

        Never for an epoch that was not validated; always for a validated one without
        validation pixels (a run with no validation split: the best is the last).
        """
        if not self.validated:
            return False
        if not self.has_val:
            return True
        return math.isfinite(self.miou) and (best is None or self.miou > best)

    def iou_columns(self, classes: tuple[str, ...]) -> dict[str, float | None]:
        """The ``iou_<class>`` columns of ``metrics.csv`` (None where undefined)."""
        return {
            f"iou_{name}": None if (not self.has_val or np.isnan(value)) else float(value)
            for name, value in zip(classes, self.matrix.iou(), strict=True)
        }


def validates(epoch: int, config: TrainConfig) -> bool:
    """Whether epoch ``epoch`` (counting from 1) is validated: each ``interval``-th, the last."""
    return epoch % config.validation.interval == 0 or epoch == config.epochs


def score_epoch(
    model: Segmenter,
    dataset: SegmentationSamples,
    indices: list[int],
    *,
    config: TrainConfig,
    device: torch.device,
    amp: torch.dtype | None,
    env: Distributed,
    epoch: int,
) -> EpochScore:
    """Validate this process's ``indices`` and sum the confusion over processes.

    An epoch that :func:`validates` skips (``epoch`` counts from 1) scores nothing: empty
    columns, never the best. Every process decides alike, so none waits on the others.
    """
    if not validates(epoch, config):
        empty = ConfusionMatrix(dataset.num_classes, device=device)
        return EpochScore(empty, has_val=False, miou=math.nan, validated=False)
    matrix = validate(
        model, dataset, indices, threshold=config.validation.threshold, device=device, amp=amp
    )
    if env.enabled:
        dist.all_reduce(matrix.matrix)
    has_val = len(dataset) > 0 and matrix.pixels > 0
    return EpochScore(matrix, has_val, matrix.miou() if has_val else float("nan"))


def metrics_columns(classes: tuple[str, ...]) -> list[str]:
    """The columns of ``metrics.csv``, in order."""
    return [
        "epoch",
        "iterations",
        "lr",
        "train_loss",
        "val_miou",
        *(f"iou_{c}" for c in classes),
        "seconds",
    ]


def metrics_row(
    epoch: int,
    iterations: int,
    lr: float,
    train_loss: float,
    score: EpochScore,
    classes: tuple[str, ...],
) -> dict[str, Any]:
    """One row of ``metrics.csv`` without its ``seconds`` (``epoch`` counts from 1)."""
    return {
        "epoch": epoch,
        "iterations": iterations,
        "lr": lr,
        "train_loss": train_loss,
        "val_miou": score.miou if score.has_val else None,
        **score.iou_columns(classes),
    }
