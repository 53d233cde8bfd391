"""The pieces a :class:`~fewshot_seg.train.loop.Trainer` is built from, one step each.

Data (every label read and checked before the run folder exists), the class weights, the
model with its optimizer and AMP scaler, the DDP wrapper and the training loader
(docs/training.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.core.parallel import worker_context
from fewshot_seg.model.segmenter import Segmenter
from fewshot_seg.model.weights import load_pretrained_encoder
from fewshot_seg.train.class_weights import label_statistics, resolve_class_weights
from fewshot_seg.train.composition import Composition
from fewshot_seg.train.config import TrainConfig
from fewshot_seg.train.data import SegmentationSamples, pad_collate, worker_init
from fewshot_seg.train.distributed import Distributed


def micro_batch_size(config: TrainConfig, env: Distributed) -> int:
    """The batch of one forward pass: ``batch_size`` / (``accumulate`` x processes).

    Raises:
        FewshotError: ``batch_size`` is not divisible by that.
    """
    per_step = env.world_size * config.accumulate
    if config.batch_size % per_step:
        raise FewshotError(
            "batch_size",
            f"{config.batch_size} is not divisible by accumulate x processes = {per_step}",
        )
    return config.batch_size // per_step


@dataclass
class TrainingData:
    """The samples of a run and the class weights of its loss.

    Attributes:
        train_set: the training samples (augmented, seeded by (seed, epoch, index)).
        val_set: the validation samples (whole images at ``validation.scale``).
        class_counts: (C,) labelled pixels per class in the training labels.
        class_weights: (C,) the loss's class weights (``loss.class_weights``).
        weights: the same as a float32 tensor on the training device.
    """

    train_set: SegmentationSamples
    val_set: SegmentationSamples
    class_counts: np.ndarray
    class_weights: Any
    weights: torch.Tensor


def _samples(items: list, num_classes: int, **options: Any) -> SegmentationSamples:
    """The samples of composition ``items`` (their image and label paths)."""
    images = [it.sample.image for it in items]
    return SegmentationSamples(images, [it.sample.label for it in items], num_classes, **options)


def read_training_data(
    config: TrainConfig, composition: Composition, device: torch.device
) -> TrainingData:
    """The training and validation samples, every label checked, and the class weights.

    Raises:
        FewshotError: a label that cannot be read or holds a value outside the ontology.
    """
    n_cls = composition.ontology.num_classes
    train_set = _samples(
        composition.of_role("train"),
        n_cls,
        augment=config.augment,
        seed=config.seed,
        cache_bytes=config.cache_mb << 20,
    )
    val_set = _samples(composition.of_role("val"), n_cls, scale=config.validation.scale)
    # Every label is read and checked here, before the run folder exists: a bad label
    # fails the start, not epoch 3 (and leaves nothing behind).
    counts, presence = label_statistics(train_set.labels, n_cls, train_set.images)
    label_statistics(val_set.labels, n_cls, val_set.images)
    weights = resolve_class_weights(
        config.loss.class_weights, ontology=composition.ontology, counts=counts, presence=presence
    )
    tensor = torch.tensor(weights, dtype=torch.float32, device=device)
    return TrainingData(train_set, val_set, counts, weights, tensor)


def build_model(
    config: TrainConfig,
    ontology: Ontology,
    *,
    device: torch.device,
    amp: torch.dtype | None,
    pretrained: bool,
) -> tuple[Segmenter, torch.optim.SGD, torch.amp.GradScaler]:
    """The Segmenter, its SGD optimizer and the AMP loss scaler.

    The weights are initialised from ``config.seed`` (every process alike); with
    ``pretrained`` the whole model is then loaded from ``config.load_from`` when it is set,
    else the encoder from ``config.pretrained`` (a resumed run loads its state instead).
    """
    torch.manual_seed(config.seed)
    model = Segmenter(config.segmenter_config(ontology.num_classes)).to(device)
    model.ontology = ontology
    if pretrained and config.load_from is not None:
        load_whole_model(model, config.load_from)
    elif pretrained:
        load_pretrained_encoder(model, config.pretrained)
        model.to(device)
    optimizer = torch.optim.SGD(
        model.parameters(),
        lr=config.optimizer.lr,
        momentum=config.optimizer.momentum,
        weight_decay=config.optimizer.weight_decay,
    )
    scaler = torch.amp.GradScaler("cuda", enabled=amp == torch.float16 and device.type == "cuda")
    return model, optimizer, scaler


def load_whole_model(model: Segmenter, path: str) -> None:
    """``load_from``: every weight of ``model`` from a checkpoint of the same architecture.

    Raises:
        FewshotError: a checkpoint of another class count or architecture, named.
    """
    from fewshot_seg.model.io import load_model

    source = load_model(path)
    if source.n_cls != model.n_cls:
        raise FewshotError(
            path, f"load_from: {source.n_cls} classes, the training data has {model.n_cls}"
        )
    state = source.state_dict()
    ours = model.state_dict()
    differ = [k for k in ours if k not in state or state[k].shape != ours[k].shape]
    if differ or set(state) - set(ours):
        named = ", ".join((differ or sorted(set(state) - set(ours)))[:3])
        raise FewshotError(path, f"load_from: not the model section's architecture ({named})")
    with torch.no_grad():
        for key, value in ours.items():
            value.copy_(state[key])


def wrap_for_processes(
    model: Segmenter, env: Distributed, device: torch.device
) -> tuple[torch.nn.Module, Any]:
    """DDP around the model and a CPU group for stop requests (on several processes).

    Returns:
        ``(net, control group)``: the module to train (the model itself on one process)
        and the gloo group stop requests are agreed on (None: the default group).
    """
    net: torch.nn.Module = model
    # Stop requests are agreed on over a CPU (gloo) group: reading the flag back from an
    # NCCL all-reduce would make the host wait for the GPU after every step.
    control = dist.new_group(backend="gloo") if env.enabled and device.type == "cuda" else None
    if env.enabled:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    return net, control


def training_loader(
    samples: SegmentationSamples,
    sampler: Any,
    *,
    micro_batch: int,
    workers: int,
    device: torch.device,
    config: TrainConfig,
) -> torch.utils.data.DataLoader:
    """The training loader: ``micro_batch`` samples at a time in ``sampler``'s order."""
    return torch.utils.data.DataLoader(
        samples,
        batch_size=micro_batch,
        sampler=sampler,
        num_workers=workers,
        collate_fn=pad_collate,
        pin_memory=device.type == "cuda",
        worker_init_fn=worker_init if workers else None,
        persistent_workers=workers > 0,
        prefetch_factor=2 if workers else None,
        # Its own generator: creating an iterator then draws no number from the global
        # RNG (which drives dropout), so a resumed run's streams match an uninterrupted one.
        generator=torch.Generator().manual_seed(config.seed),
        # Workers start from a clean fork server with torch imported, not a fork of this
        # process: a fork taken while OpenCV's or OpenMP's thread pools hold a lock can
        # deadlock the worker (seen here once in a few hundred starts).
        multiprocessing_context=worker_context() if workers else None,
    )
