"""The training state of exact resume: ``checkpoints/state.pt`` of the run folder.

The state holds the weights, the optimizer, the scheduler position (epoch, iteration and,
for a run stopped mid-epoch, the steps and micro-batches of the epoch done and its loss so
far), the AMP scaler and every process's RNG states (docs/training.md). Resuming from it
ends with the same weights as an uninterrupted run (bit-identical on the CPU).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch


def rng_state(device: torch.device) -> dict[str, Any]:
    """This process's RNG states: torch (dropout, drop-path), CUDA, Python and numpy.

    In tensors and plain values, which ``torch.load(weights_only=True)`` reads back.
    """
    legacy = np.random.get_state()
    # numpy's global RandomState is an MT19937, whose legacy state is a tuple (a dict only for
    # other bit generators).
    assert isinstance(legacy, tuple)
    kind, keys, position, has_gauss, gauss = legacy
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), position, has_gauss, gauss],
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    """Restore the RNG states :func:`rng_state` saved (older states may lack some)."""
    torch.set_rng_state(state["torch"])
    if "python" in state:
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
    if "numpy" in state:
        kind, keys, position, has_gauss, gauss = state["numpy"]
        np.random.set_state((kind, keys.numpy().astype(np.uint32), position, has_gauss, gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


@dataclass
class ResumePoint:
    """Where a run continues: after ``epoch`` epochs and ``iteration`` optimizer steps.

    Attributes:
        epoch: complete epochs (the next epoch's index).
        iteration: optimizer steps done in all (the poly schedule's position).
        step: optimizer steps done in the epoch ``epoch`` by a mid-epoch state (0: none).
        micro: micro-batches done in it.
        loss: 0-d float64, this process's loss summed over those micro-batches.
        best_miou: the best validation mIoU so far.
    """

    epoch: int = 0
    iteration: int = 0
    step: int = 0
    micro: int = 0
    loss: torch.Tensor = field(default_factory=lambda: torch.zeros((), dtype=torch.float64))
    best_miou: float | None = None


def resume_point(state: dict[str, Any], rank: int, world_size: int) -> ResumePoint:
    """The position a ``state.pt`` document records, for process ``rank`` of ``world_size``.

    A state written by another number of processes keeps its epoch and iteration; the
    loss of a mid-epoch state is then unknown here (0).
    """
    sums = state.get("loss_sum") or [0.0] * len(state["rng"])
    best = state.get("best_miou")
    point = ResumePoint(
        epoch=int(state["epoch"]),
        iteration=int(state["iteration"]),
        step=int(state.get("step_in_epoch", 0)),
        micro=int(state.get("micro_in_epoch", 0)),
        best_miou=None if best is None else float(best),
    )
    if len(sums) == world_size:
        point.loss = torch.tensor(float(sums[rank]), dtype=torch.float64)
    return point
