"""Choosing the torch device, in one place for training, evaluation, prediction and mapping."""

from __future__ import annotations

import torch

from fewshot_seg.core.errors import FewshotError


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
