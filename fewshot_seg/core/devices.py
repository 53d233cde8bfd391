"""Choosing the torch device, in one place for training, evaluation, prediction and mapping."""

from __future__ import annotations

import time

import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.parallel import default_workers


def select_device(name: str = "auto", local_rank: int = 0) -> torch.device:
    """``auto``: CUDA (this process's GPU), then Apple MPS, then CPU; or an explicit name."""
    if name != "auto":
        try:
            device = torch.device(name)
        except RuntimeError:
            raise FewshotError("device", f"unknown device {name!r}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise FewshotError("device", "cuda requested but no CUDA device is available")
        return device
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return torch.device("mps")
    return torch.device("cpu")


def choose_threads(requested: int = 0) -> int:
    """The torch CPU threads to train with.

    ``requested`` if > 0, else the faster of one thread and every core on a few steps of a
    small model. OpenMP's worker threads spin while they wait for each other; on a machine
    whose cores other programs also use, a descheduled thread stalls the rest, and two
    threads can be several times slower than one. Timing both (about a second) is more
    reliable than guessing from the load average.
    """
    if requested > 0:
        return requested
    cores = default_workers()  # the cores this process may run on
    if cores <= 1:
        return 1
    layer = torch.nn.TransformerEncoderLayer(64, 2, 256, batch_first=True)
    x = torch.randn(8, 144, 64)
    seconds: dict[int, float] = {}
    for threads in (1, cores):
        torch.set_num_threads(threads)
        layer(x).sum().backward()  # warm-up
        start = time.perf_counter()
        for _ in range(5):
            layer(x).sum().backward()
        seconds[threads] = time.perf_counter() - start
    return min(seconds, key=lambda threads: seconds[threads])
