"""The process group of a multi-GPU / multi-node run (torchrun), and what it agrees on.

``torchrun --nproc_per_node N -m fewshot_seg train ...`` sets ``WORLD_SIZE``, ``RANK`` and
``LOCAL_RANK``; each process trains on its shard, DDP averages the gradients, and only
rank 0 writes (docs/training.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from fewshot_seg.core.devices import select_device


@dataclass
class Distributed:
    """This process's place in the run: ``rank`` of ``world_size`` (one process: 0 of 1).

    Attributes:
        rank: the global rank (0 writes the run folder).
        world_size: the number of processes.
        local_rank: the rank on this machine (its GPU index).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        """Whether there is more than one process (a process group to talk to)."""
        return self.world_size > 1

    @property
    def main(self) -> bool:
        """Whether this is rank 0, the process that writes."""
        return self.rank == 0

    def barrier(self) -> None:
        """Wait for every process (nothing on one process)."""
        if self.enabled:
            dist.barrier()


def init_distributed(device_name: str) -> tuple[Distributed, torch.device]:
    """Join the process group torchrun (or a test) set up through the environment."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed(), select_device(device_name)
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", str(rank)))
    device = select_device(device_name, local_rank)
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        restart = os.environ.get("TORCHELASTIC_RESTART_COUNT")
        if restart is None:
            dist.init_process_group(backend=backend, rank=rank, world_size=world)
        else:
            # A restarted elastic group meets in torchrun's store, which still holds the
            # dead group's addresses under the default keys: each attempt gets its own.
            store, _, _ = next(dist.rendezvous("env://", rank=rank, world_size=world))
            store = dist.PrefixStore(f"fewshot_seg/attempt_{restart}", store)
            dist.init_process_group(backend=backend, store=store, rank=rank, world_size=world)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return Distributed(rank, world, local_rank), device


def gather(value: Any, env: Distributed) -> list[Any]:
    """``value`` of every process, in rank order (a one-item list on one process)."""
    if not env.enabled:
        return [value]
    out: list[Any] = [None] * env.world_size
    dist.all_gather_object(out, value)
    return out


def global_denominator(
    denominator: torch.Tensor, env: Distributed
) -> tuple[torch.Tensor | None, Any]:
    """The loss denominator of the global micro-batch, to normalise the loss by.

    DDP averages gradients over processes, so each process divides its loss sum by
    ``global denominator / processes``: the result is the sum over the global batch divided
    by its denominator (labelled pixels, their class weights or all pixels:
    :func:`fewshot_seg.train.loss.loss_denominator`), as one process with the whole batch
    computes. (A mean of per-process means would weigh a process with fewer labelled pixels
    more.) The sum is taken asynchronously while the forward pass runs.

    Args:
        denominator: 0-d float32, this process's micro-batch's own denominator.
        env: the process group.

    Returns:
        ``(sum, work)``: a 0-d float32 tensor that holds the sum over processes once
        ``work`` is waited for; ``(None, None)`` on one process (the batch's own value).
    """
    if not env.enabled:
        return None, None
    total = denominator.detach().to(torch.float32).clone()
    return total, dist.all_reduce(total, async_op=True)
