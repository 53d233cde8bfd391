"""Training data: reading, augmentation (resize, crop, flip, colour), seeded sampling, batching.

Augmentation follows mmsegmentation's pipeline of the paper's appendix: random rescale to a
target scale times a ratio (aspect kept), random crop (with a probability), horizontal flip.
Labels are resized with nearest neighbour, and every pixel that padding adds is 255 (ignored),
so augmentation never invents labels.

Every random choice comes from a generator seeded by (seed, epoch, sample index): a sample's
augmentation does not depend on which worker or process loads it, so a resumed run repeats
an interrupted one exactly. The sampler therefore yields ``(epoch, index)`` keys.
"""

from __future__ import annotations

import math
import os
import signal
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX
from fewshot_seg.formats.dataset import check_label_fits_image, check_label_values
from fewshot_seg.formats.images import read_label, read_rgb
from fewshot_seg.train.config import AugmentConfig
from fewshot_seg.train.photometric import draw_photometric, photometric_distortion


def rescale(
    image: np.ndarray, label: np.ndarray, scale: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Resize so the image fits ``scale`` = (width, height) keeping its aspect (mmcv rescale).

    Args:
        image: (H, W, 3) uint8.
        label: (H, W) uint8.
        scale: target (long, short) edges in pixels, given as (width, height).

    Returns:
        the resized image (bilinear) and label (nearest neighbour).
    """
    height, width = label.shape
    long_edge, short_edge = max(scale), min(scale)
    factor = min(long_edge / max(height, width), short_edge / min(height, width))
    size = (max(1, int(width * factor + 0.5)), max(1, int(height * factor + 0.5)))
    if size == (width, height):
        return image, label
    image = cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
    label = cv2.resize(label, size, interpolation=cv2.INTER_NEAREST)
    return image, label


#: Crops drawn at most per sample when ``cat_max_ratio`` < 1 (mmseg's RandomCrop: 10).
CROP_TRIES = 10


def random_crop(
    image: np.ndarray,
    label: np.ndarray,
    *,
    crop: tuple[int, int],
    rng: np.random.Generator,
    cat_max_ratio: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A random (width, height) ``crop``; a smaller image is padded (image 0, label 255).

    With ``cat_max_ratio`` < 1 the crop is re-drawn, up to :data:`CROP_TRIES` times in all,
    while one class holds more than that share of the crop's labelled pixels (mmseg's
    RandomCrop; a crop of a single class is re-drawn too, and the last draw is kept), so
    that crops of open ground or sky give way to ones that also hold a rock or water. With
    1.0 (off) one crop is drawn, consuming the same random numbers as before the option.
    """
    crop_w, crop_h = crop
    height, width = label.shape
    pad_h, pad_w = max(0, crop_h - height), max(0, crop_w - width)
    if pad_h or pad_w:
        image = np.pad(image, ((0, pad_h), (0, pad_w), (0, 0)))
        label = np.pad(label, ((0, pad_h), (0, pad_w)), constant_values=IGNORE_INDEX)
        height, width = label.shape
    for _ in range(CROP_TRIES if cat_max_ratio < 1.0 else 1):
        top = int(rng.integers(0, height - crop_h + 1))
        left = int(rng.integers(0, width - crop_w + 1))
        window = label[top : top + crop_h, left : left + crop_w]
        counts = np.bincount(window.ravel(), minlength=256)[:IGNORE_INDEX]
        counts = counts[counts > 0]
        if len(counts) > 1 and counts.max() < cat_max_ratio * counts.sum():
            break
    return image[top : top + crop_h, left : left + crop_w], window


def augment(
    image: np.ndarray, label: np.ndarray, *, config: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The training augmentation of one sample (shapes as in :func:`rescale`).

    Rescale, crop, flip and photometric distortion (mmseg's order). The distortion's random
    numbers are drawn after the flip's, so turning it on or off leaves every crop and flip
    of a run as it was. It is per pixel with one draw per image, so it is applied before
    the flip, where a crop's padding is still at its bottom and right, and only to the
    image's own pixels: mmseg pads after it.
    """
    if config.scale is not None:
        ratio = rng.uniform(*config.ratio_range)
        image, label = rescale(image, label, (config.scale[0] * ratio, config.scale[1] * ratio))
    height, width = label.shape
    if config.crop is not None and rng.random() < config.crop_prob:
        image, label = random_crop(
            image, label, crop=config.crop, rng=rng, cat_max_ratio=config.cat_max_ratio
        )
    flip = rng.random() < config.flip_prob
    if config.photometric is not None:
        inside = (slice(0, min(height, image.shape[0])), slice(0, min(width, image.shape[1])))
        draw = draw_photometric(config.photometric, rng)
        image = np.array(image, copy=True)
        image[inside] = photometric_distortion(image[inside], draw)
    if flip:
        image, label = image[:, ::-1], label[:, ::-1]
    return np.ascontiguousarray(image), np.ascontiguousarray(label)


class SegmentationSamples(torch.utils.data.Dataset):
    """Image / label pairs, augmented per (epoch, index) key.

    Args:
        images, labels: paths of the RGB images and label PNGs, one pair per sample.
        num_classes: label values must be < num_classes or 255.
        augment: the training augmentation, or None (validation).
        seed: the run's seed.
        scale: for validation, (width, height) to resize to (None: as stored).
        cache_bytes: keep up to this many bytes of decoded samples in memory (per process:
            each DataLoader worker has its own). Few-shot training sets are small and seen
            for ~100 epochs, so decoding them once removes most of the loading cost.

    ``dataset[(epoch, index)]`` is ``(image (H, W, 3) uint8, label (H, W) uint8)``: channels
    last as decoded, so that :func:`pad_collate` copies contiguous rows (a per-sample copy of
    a channels-first view is ~50x slower).
    """

    def __init__(
        self,
        images: Sequence[Path],
        labels: Sequence[Path],
        num_classes: int,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        scale: tuple[int, int] | None = None,
        cache_bytes: int = 0,
    ) -> None:
        if len(images) != len(labels):
            raise ValueError("one label per image")
        self.images = [Path(p) for p in images]
        self.labels = [Path(p) for p in labels]
        self.num_classes = num_classes
        self.augment = augment
        self.seed = seed
        self.scale = scale
        self.cache_bytes = cache_bytes
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cached = 0

    def __len__(self) -> int:
        return len(self.images)

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The stored (H, W, 3) uint8 image and (H, W) uint8 label of a sample.

        Read-only: they may be the cached arrays; augmentation makes new ones.
        """
        cached = self._cache.get(index)
        if cached is not None:
            return cached
        image = read_rgb(self.images[index])
        label = read_label(self.labels[index])
        if label.dtype != np.uint8:
            raise FewshotError(self.labels[index], "label PNG must be 8-bit")
        check_label_fits_image(label, image, self.labels[index])
        check_label_values(label, self.num_classes, self.labels[index])
        size = image.nbytes + label.nbytes
        if self._cached + size <= self.cache_bytes:
            self._cache[index] = (image, label)
            self._cached += size
        return image, label

    def __getitem__(self, key: tuple[int, int] | int) -> tuple[torch.Tensor, torch.Tensor]:
        epoch, index = key if isinstance(key, tuple) else (0, key)
        image, label = self.load(index)
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, epoch, index])
            image, label = augment(image, label, config=self.augment, rng=rng)
        elif self.scale is not None:
            image = cv2.resize(image, self.scale, interpolation=cv2.INTER_LINEAR)
            label = cv2.resize(label, self.scale, interpolation=cv2.INTER_NEAREST)
        # Never hand out the cached arrays themselves: a consumer may write into the tensor.
        if image is self._cache.get(index, (None,))[0] or not image.flags.writeable:
            image = image.copy()
        if label is self._cache.get(index, (None, None))[1] or not label.flags.writeable:
            label = label.copy()
        return torch.from_numpy(image), torch.from_numpy(label)


class EpochSampler(torch.utils.data.Sampler):
    """Shuffled ``(epoch, index)`` keys, sharded over processes like DistributedSampler.

    The order of an epoch depends only on (seed, epoch); with several processes the
    permutation is padded by repeating its start to a multiple of ``world_size`` and
    process ``rank`` takes every ``world_size``-th index, so all shards have one length.
    ``set_epoch(epoch, start)`` skips the first ``start`` keys of the shard (a run resumed
    mid-epoch); ``len`` stays the shard's full length.
    """

    def __init__(
        self,
        size: int,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        *,
        shuffle: bool = True,
    ) -> None:
        self.size = size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.shuffle = shuffle
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        """Draw the keys of ``epoch``, skipping the first ``start`` of this shard."""
        self.epoch = epoch
        self.start = start

    def __len__(self) -> int:
        return math.ceil(self.size / self.world_size)

    def epoch_order(self) -> list[int]:
        """The epoch's image indices before sharding, the same on every process.

        A pure function of (seed, epoch), which is what lets a resumed run skip ``start`` keys.
        """
        if not self.shuffle:
            return list(range(self.size))
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return torch.randperm(self.size, generator=generator).tolist()

    def __iter__(self) -> Iterator[tuple[int, int]]:
        order = self.epoch_order()
        total = len(self) * self.world_size
        order += order[: total - len(order)] if total > len(order) else []
        while len(order) < total:  # fewer samples than processes
            order += order[: total - len(order)]
        for index in order[self.rank : total : self.world_size][self.start :]:
            yield (self.epoch, index)


def pad_collate(
    batch: list[tuple[torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack samples of different sizes, padding to the largest.

    Args:
        batch: (image (H, W, 3) uint8, label (H, W) uint8) pairs.

    Returns:
        images (B, 3, H, W) uint8 (padding 0), labels (B, H, W) uint8 (padding 255) and
        sizes (B, 2) int64 (height, width) of each sample's real extent: the padding is set
        to 0 after normalisation, as the original pads normalised images with zeros.
        ``images`` is a channels-first *view* of channels-last memory: the one transposing
        copy is left to :func:`normalise_batch`, which makes it while converting to float.
    """
    height = max(label.shape[0] for _, label in batch)
    width = max(label.shape[1] for _, label in batch)
    sizes = torch.tensor([label.shape for _, label in batch], dtype=torch.int64).view(-1, 2)
    if bool((sizes == torch.tensor([height, width])).all()):
        # Fixed-size crops (the usual training case): one stack, no padding.
        images = torch.stack([image for image, _ in batch])
        labels = torch.stack([label for _, label in batch])
    else:
        images = torch.zeros((len(batch), height, width, 3), dtype=torch.uint8)
        labels = torch.full((len(batch), height, width), IGNORE_INDEX, dtype=torch.uint8)
        for i, (image, label) in enumerate(batch):
            h, w = label.shape
            images[i, :h, :w] = image
            labels[i, :h, :w] = label
    return images.permute(0, 3, 1, 2), labels, sizes


def normalise_batch(
    images: torch.Tensor,
    sizes: torch.Tensor,
    *,
    mean: Sequence[float],
    std: Sequence[float],
) -> torch.Tensor:
    """(B, 3, H, W) uint8 -> contiguous float32 ``(x / 255 - mean) / std``, padding set to 0.

    Done on the training device, so that workers move uint8 (4x less than float). One
    converting copy and one fused multiply-add per batch: on a CPU this runs in the step's
    own thread, where every millisecond is a millisecond less of training.
    """
    batch, _, height, width = images.shape
    x = torch.empty((batch, 3, height, width), dtype=torch.float32, device=images.device)
    x.copy_(images)
    std_t = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
    mean_t = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    scale = (1.0 / (255.0 * std_t)).to(x.device)
    offset = (-mean_t / std_t).to(x.device)
    x.mul_(scale).add_(offset)
    sizes = sizes.to(x.device)
    if bool((sizes[:, 0] < height).any() or (sizes[:, 1] < width).any()):
        rows = torch.arange(height, device=x.device).view(1, height, 1)
        cols = torch.arange(width, device=x.device).view(1, 1, width)
        inside = (rows < sizes[:, 0].view(-1, 1, 1)) & (cols < sizes[:, 1].view(-1, 1, 1))
        x.mul_(inside.unsqueeze(1))
    return x


def resolve_workers(setting: int | str, device: torch.device) -> int:
    """The number of DataLoader workers for ``workers: auto`` (an int is kept as given).

    Workers only speed training up when they run on cores the step leaves free. On a CPU the
    step's own threads (``torch.get_num_threads()``) take the cores: workers there compete
    with the forward/backward pass, and on a machine with no spare core loading in the
    training process is faster (``benchmarks/bench_train.py`` measures both). With an
    accelerator the process mostly waits for the device, so all cores but one are spare.
    Under torchrun the cores are shared by the ``LOCAL_WORLD_SIZE`` processes of a node.
    """
    if setting != "auto":
        return int(setting)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    per_process = max(1, (cores or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    if device.type == "cpu":
        return max(0, min(4, per_process - torch.get_num_threads()))
    return max(0, min(8, per_process - 1))


def worker_init(_: int) -> None:
    """DataLoader workers: one OpenCV thread each (the workers are the parallelism).

    SIGHUP is unblocked: a fork server's worker inherits the server's block of it
    (:func:`fewshot_seg.core.parallel.worker_context`).
    """
    cv2.setNumThreads(1)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGHUP})
