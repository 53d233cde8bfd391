"""Which training images an epoch draws.

Uniform shuffling (or the fixed order), DAFormer's rare-class sampling, or a fixed share of
in-biome samples.

Rare-class sampling (Hoyer et al., DAFormer, CVPR 2022, section 3.3) fights a long-tailed
class distribution by drawing images that hold rare classes more often: class c is drawn with
probability ``P(c) = exp((1 - f_c) / T) / sum_k exp((1 - f_k) / T)``, where ``f_c`` is c's
share of the labelled pixels of the training set and ``T`` the temperature (small T: the rare
classes dominate; large T: uniform over classes), then an image holding c is drawn uniformly.
With sparse labels a rock with 3% of the labelled pixels is seen in every few batches instead
of every few epochs.

Both samplers yield ``(epoch, index)`` keys whose order is a pure function of (seed, epoch,
dataset), sharded over processes as :class:`~fewshot_seg.train.data.EpochSampler`, so a run
resumed mid-epoch can skip the keys already trained on.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.images import read_label
from fewshot_seg.train.config import SamplingConfig
from fewshot_seg.train.data import EpochSampler


def class_pixels_per_image(label_paths: Sequence[Path], num_classes: int) -> np.ndarray:
    """(N, C) int64 labelled pixels of each class in each label image (255 not counted)."""
    out = np.zeros((len(label_paths), num_classes), dtype=np.int64)
    for i, path in enumerate(label_paths):  # one bincount per image, not per pixel
        out[i] = np.bincount(read_label(path).ravel(), minlength=256)[:num_classes]
    return out


def rare_class_probabilities(pixels: np.ndarray, temperature: float) -> np.ndarray:
    """(C,) float64 DAFormer class probabilities from (N, C) per-image pixel counts.

    0 for a class no image holds.
    """
    totals = pixels.sum(axis=0).astype(np.float64)
    present = totals > 0
    freq = totals / max(totals.sum(), 1.0)
    logits = np.where(present, (1.0 - freq) / temperature, -np.inf)
    logits -= logits[present].max()
    p = np.exp(logits)
    return p / p.sum()


class RareClassSampler(EpochSampler):
    """DAFormer's rare-class sampling, ``len(dataset)`` draws per epoch (with replacement).

    Args:
        pixels: (N, C) labelled pixels per image and class (:func:`class_pixels_per_image`).
        temperature: T of the class distribution.
        seed, rank, world_size: as :class:`~fewshot_seg.train.data.EpochSampler`.
    """

    def __init__(
        self,
        pixels: np.ndarray,
        temperature: float,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        super().__init__(len(pixels), seed, rank, world_size, shuffle=True)
        self.class_probability = rare_class_probabilities(pixels, temperature)
        self.holders = [np.flatnonzero(pixels[:, c] > 0) for c in range(pixels.shape[1])]

    def epoch_order(self) -> list[int]:
        """The epoch's ``len(dataset)`` image indices, the same on every process."""
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        draws = torch.rand(2, self.size, generator=generator, dtype=torch.float64).numpy()
        cdf = np.cumsum(self.class_probability)
        classes = np.minimum(np.searchsorted(cdf, draws[0] * cdf[-1], side="right"), len(cdf) - 1)
        order = np.empty(self.size, dtype=np.int64)
        for c in np.unique(classes):  # one vectorised pick per class, not per draw
            holders = self.holders[c]
            picks = classes == c
            order[picks] = holders[(draws[1][picks] * len(holders)).astype(np.int64)]
        return order.tolist()


class InBiomeShareSampler(EpochSampler):
    """``len(dataset)`` draws per epoch of which ``round(share * len)`` are in-biome samples.

    The in-biome draws go through shuffled passes over the in-biome samples (each sample
    once per pass, as many passes as the share needs); the out-of-biome draws are a shuffled
    subset of the out-of-biome samples, different each epoch. The two are then interleaved
    in a random order. Like every sampler here, the order is a pure function of
    (seed, epoch).

    Args:
        in_biome: (N,) bool, True for the in-biome training samples.
        share: the in-biome share of the draws, in (0, 1).
        seed, rank, world_size: as :class:`~fewshot_seg.train.data.EpochSampler`.
    """

    def __init__(
        self, in_biome: np.ndarray, share: float, seed: int = 0, rank: int = 0, world_size: int = 1
    ) -> None:
        super().__init__(len(in_biome), seed, rank, world_size, shuffle=True)
        self.inside = np.flatnonzero(in_biome)
        self.outside = np.flatnonzero(~np.asarray(in_biome, bool))
        wanted = int(round(share * self.size))
        # Neither side can vanish: an in-biome set always gets a draw, and the out-of-biome
        # side never needs more draws than it has samples.
        self.n_inside = min(max(wanted, 1), self.size) if len(self.inside) else 0
        self.n_inside = max(self.n_inside, self.size - len(self.outside))

    def epoch_order(self) -> list[int]:
        """The epoch's ``len(dataset)`` image indices, the same on every process."""
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        passes = -(-self.n_inside // max(len(self.inside), 1))
        draws = [
            self.inside[torch.randperm(len(self.inside), generator=generator).numpy()]
            for _ in range(passes)
        ]
        inside = np.concatenate(draws)[: self.n_inside] if draws else np.zeros(0, np.int64)
        n_outside = self.size - self.n_inside
        outside = self.outside[torch.randperm(len(self.outside), generator=generator).numpy()]
        order = np.concatenate([inside, outside[:n_outside]])
        return order[torch.randperm(len(order), generator=generator).numpy()].tolist()


def make_sampler(
    config: SamplingConfig,
    label_paths: Sequence[Path],
    *,
    num_classes: int,
    seed: int,
    rank: int = 0,
    world_size: int = 1,
    in_biome: Sequence[bool] | None = None,
) -> EpochSampler:
    """The sampler a training config asks for (``sampling.mode``, ``sampling.in_biome_share``).

    Args:
        config: the training config's ``sampling`` section.
        label_paths: (N,) the training label PNGs (read for ``rare_class``).
        num_classes: C, the ontology's class count.
        seed: the run's seed; the order of an epoch depends on (seed, epoch) only.
        rank: this process's rank among ``world_size`` (each takes its shard).
        world_size: the number of training processes.
        in_biome: (N,) True for the in-biome training samples (None: there are none); used
            by ``in_biome_share``, which is ignored when no sample is in-biome (a zero-shot
            run of the same recipe).

    Raises:
        FewshotError: ``in_biome_share`` with ``mode: rare_class`` (they are not combined).
    """
    share = config.in_biome_share
    has_in_biome = in_biome is not None and any(in_biome)
    if share is not None and config.mode != "uniform":
        raise FewshotError(
            "sampling.in_biome_share", f"works with sampling.mode uniform, not {config.mode}"
        )
    if config.mode == "rare_class":
        pixels = class_pixels_per_image(label_paths, num_classes)
        return RareClassSampler(pixels, config.temperature, seed, rank, world_size)
    if share is not None and has_in_biome:
        mask = np.asarray(in_biome, bool)
        return InBiomeShareSampler(mask, share, seed, rank, world_size)
    shuffle = config.mode != "sequential"
    return EpochSampler(len(label_paths), seed, rank, world_size, shuffle=shuffle)
