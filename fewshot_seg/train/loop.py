"""The training loop of ``fewshot train``: SGD + poly decay, weighted CE, validation mIoU,
exact resume, DistributedDataParallel under torchrun.

Exact resume: the sampler and the augmentation are seeded by (seed, epoch, index); the
training state (weights, optimizer, scheduler position, every process's RNG state, AMP
scaler) is saved after each epoch. A run killed at any point and resumed therefore ends with
the same weights as an uninterrupted one (bit-identical on the CPU).

Multi-GPU / multi-node: launched by ``torchrun --nproc_per_node N -m fewshot_seg train ...``,
each process trains on its shard (:class:`~fewshot_seg.train.data.EpochSampler`), gradients
are averaged by DDP, validation confusion matrices are summed, and only rank 0 writes.
``batch_size`` is the effective batch: micro-batch x ``accumulate`` x processes.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
import torch.distributed as dist
import yaml

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.devices import select_device
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology, ontology_from_dict
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.model.io import read_checkpoint_document, save_checkpoint
from fewshot_seg.model.segmenter import Segmenter
from fewshot_seg.model.weights import load_pretrained_encoder
from fewshot_seg.train.class_weights import (
    class_weights_json,
    label_statistics,
    resolve_class_weights,
)
from fewshot_seg.train.composition import Composition
from fewshot_seg.train.config import TrainConfig, load_train_config
from fewshot_seg.train.data import (
    SegmentationSamples,
    normalise_batch,
    pad_collate,
    resolve_workers,
    worker_init,
)
from fewshot_seg.train.loss import weighted_cross_entropy
from fewshot_seg.train.preemption import Preempted, StopRequests, kill_point_for_tests
from fewshot_seg.train.sampling import make_sampler

ProgressCallback = Callable[[dict[str, Any]], None]


@dataclass
class TrainResult:
    """What a finished (or capped) training call leaves, for callers and tests."""

    run: Path
    epochs_done: int
    metrics: list[dict[str, Any]]
    best_miou: float | None
    state_dict: dict[str, torch.Tensor] = field(repr=False, default_factory=dict)


# ----------------------------------------------------------------------------- environment


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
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


def poly_lr(base: float, min_lr: float, power: float, iteration: int, total: int) -> float:
    """Mmsegmentation's PolyLR: ``(base - min) * (1 - it / total) ** power + min``."""
    progress = min(iteration / max(total, 1), 1.0)
    return (base - min_lr) * (1.0 - progress) ** power + min_lr


def _worker_context() -> Any:
    import multiprocessing

    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else None)


def _amp_dtype(config: TrainConfig, device: torch.device) -> torch.dtype | None:
    if device.type != "cuda" or config.amp is False:
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


# ----------------------------------------------------------------------------- validation


@torch.no_grad()
def validate(
    model: Segmenter,
    dataset: SegmentationSamples,
    indices: list[int],
    threshold: float,
    device: torch.device,
    amp_dtype: torch.dtype | None,
) -> ConfusionMatrix:
    """Confusion of the samples ``indices`` (whole images, one at a time)."""
    matrix = ConfusionMatrix(dataset.num_classes, threshold=threshold, device=device)
    was_training = model.training
    model.eval()
    for index in indices:
        images, labels, sizes = pad_collate([dataset[index]])
        x = normalise_batch(images.to(device), sizes, model.config.mean, model.config.std)
        with _autocast(device, amp_dtype):
            logits = model(x)
        matrix.update_logits(logits.float(), labels.to(device).long())
    model.train(was_training)
    return matrix


def _autocast(device: torch.device, dtype: torch.dtype | None):
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


# ----------------------------------------------------------------------------- the run


def _rng_state(device: torch.device) -> dict[str, Any]:
    """This process's RNG states: torch (dropout, drop-path), CUDA, Python and numpy (in
    tensors and plain values, which ``torch.load(weights_only=True)`` reads back).
    """
    kind, keys, position, has_gauss, gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), position, has_gauss, gauss],
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if "python" in state:
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
    if "numpy" in state:
        kind, keys, position, has_gauss, gauss = state["numpy"]
        np.random.set_state((kind, keys.numpy().astype(np.uint32), position, has_gauss, gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _gather(value: Any, env: Distributed) -> list[Any]:
    if not env.enabled:
        return [value]
    out: list[Any] = [None] * env.world_size
    dist.all_gather_object(out, value)
    return out


def _ontology_of_run(run: RunFolder) -> Ontology:
    """The run's ontology: its checkpoint's, or (stopped in its first epoch, no checkpoint
    yet) that of its first dataset.
    """
    if run.last.is_file():
        document = read_checkpoint_document(run.last)
        return ontology_from_dict(document["ontology"], run.last)
    from fewshot_seg.formats.dataset import read_dataset

    frame = pd.read_csv(run.composition, dtype=str, keep_default_na=False)
    if frame.empty or "dataset" not in frame.columns:
        raise FewshotError(run.composition, "no samples")
    return read_dataset(frame["dataset"].iloc[0]).ontology


def _check_scale(config: TrainConfig, images: list[Path]) -> str | None:
    """A warning when ``augment.scale`` shrinks the training images more than 4x (a tiny
    config on real images trains on thumbnails), from up to 16 image headers.
    """
    from fewshot_seg.formats.images import image_size

    if config.augment.scale is None or not images:
        return None
    picked = images[:: max(1, len(images) // 16)][:16]
    sizes = np.array([image_size(p) for p in picked], dtype=np.float64)  # (N, 2) w, h
    width, height = np.median(sizes, axis=0)
    long_edge, short_edge = max(config.augment.scale), min(config.augment.scale)
    factor = min(long_edge / max(width, height), short_edge / min(width, height))
    if factor >= 0.25:
        return None
    to = f"{round(width * factor)}x{round(height * factor)}"
    return (
        f"augment.scale {list(config.augment.scale)} shrinks the {width:.0f}x{height:.0f} "
        f"training images {1 / factor:.0f}x (to about {to}); for real images on a CPU use "
        "the 'cpu' config, or --set augment.scale=[W, H] near the image size"
    )


def _inputs_of(composition: Composition) -> list[str]:
    return sorted({item.dataset for item in composition.items})


def train_run(
    out: str | os.PathLike[str],
    config: TrainConfig | None = None,
    composition: Composition | None = None,
    resume: bool = False,
    epochs: int | None = None,
    stop_after_epoch: int | None = None,
    progress: ProgressCallback | None = None,
    overwrite: bool = False,
) -> TrainResult:
    """Train (or resume) a run into the folder ``out``.

    Args:
        out: the run folder (see :mod:`fewshot_seg.formats.run_folder`).
        config, composition: what to train on. With ``resume`` and a run folder they come
            from the folder (and may be None); without a folder ``resume`` starts the run
            from them, so that a requeued job can always pass the same arguments.
        resume: continue from ``checkpoints/state.pt``; a run folder without a state yet
            (killed in its first epoch) starts again from the beginning.
        epochs: override the config's number of epochs (the schedule follows it).
        stop_after_epoch: return after this many epochs without changing the schedule, as a
            run stopped there would (the run can be resumed).
        progress: called on rank 0 with event dicts: ``kind`` "step" (``epoch``, ``epochs``,
            ``step``, ``steps``, ``loss`` (a 0-d tensor: reading it syncs a GPU), ``lr``,
            ``images_per_s``), "epoch" (``epoch``, ``epochs``, ``train_loss``, ``val_miou``,
            ``lr``, ``images_per_s``, ``eta_s``), "notice" and "warning" (``text``).
        overwrite: replace an existing run folder (refused while another process trains it).

    Raises:
        FewshotError: existing run folder without ``resume`` / ``overwrite``, nothing to
            resume, bad data, an output inside an input.
        Preempted: SIGTERM / SIGINT / SIGUSR1 / SIGUSR2 stopped the run; its mid-epoch state
            is written.
    """
    run = RunFolder(out)
    emit = _emitter(progress)
    existing = resume and run.config.is_file()
    if resume and overwrite:
        raise FewshotError("--overwrite", "cannot be combined with --resume")
    if existing:
        # The weights come from the state: a pretrained file need not exist any more.
        restore = run.state.is_file()
        config = load_train_config(run.config, check_files=not restore)
        composition = run.read_composition(_ontology_of_run(run))
    elif config is None or composition is None:
        if resume:
            raise FewshotError(run.state, "nothing to resume: no training state in this run")
        raise ValueError("a new run needs a config and a composition")
    else:
        restore = False
    refuse_output_inside_inputs(run.root, _inputs_of(composition))
    if not existing:
        run.check_new(overwrite)
    if epochs is not None:
        config = config.model_copy(update={"epochs": int(epochs)})
    env, device = init_distributed(config.device)
    # Everything that can fail on bad input (data, weights) happens before the first write.
    trainer = Trainer(config, composition, run, env, device, restore, progress)
    if env.main:
        warning = _check_scale(config, trainer.train_set.images)
        if warning:
            emit(kind="warning", text=warning)
        if resume and not restore:
            where = "no run folder yet" if not existing else "no training state yet"
            emit(kind="notice", text=f"{run.root}: {where}: starting from the beginning")
    with contextlib.ExitStack() as stack:
        env.barrier()
        if env.main:
            if existing:
                stack.enter_context(run.locked())
            else:
                files = {
                    run.config.name: yaml.safe_dump(config.to_dict(), sort_keys=False),
                    run.composition.name: composition.to_csv(),
                    run.class_weights.name: trainer.class_weights_json(),
                }
                stack.enter_context(run.create(files, overwrite=overwrite))
            kill_point_for_tests("created", run=run.root)
        env.barrier()
        stop = stack.enter_context(StopRequests())
        return trainer.fit(stop_after_epoch, stop)


def _emitter(progress: ProgressCallback | None) -> Callable[..., None]:
    def emit(**event: Any) -> None:
        if progress is not None:
            progress(event)
        elif event.get("kind") == "warning":
            warnings.warn(event["text"], stacklevel=3)

    return emit


class Trainer:
    """One process's share of a run: data, model, optimizer, the epoch loop, the state.

    :func:`train_run` is the entry point; the benchmark drives a Trainer directly.
    """

    def __init__(
        self,
        config: TrainConfig,
        composition: Composition,
        run: RunFolder,
        env: Distributed,
        device: torch.device,
        resume: bool,
        progress: ProgressCallback | None,
    ) -> None:
        self.config, self.composition, self.run, self.env = config, composition, run, env
        self.device, self.resume, self.progress = device, resume, progress
        self.ontology = composition.ontology
        n_cls = self.ontology.num_classes
        per_step = env.world_size * config.accumulate
        if config.batch_size % per_step:
            raise FewshotError(
                "batch_size",
                f"{config.batch_size} is not divisible by accumulate x processes = {per_step}",
            )
        self.micro_batch = config.batch_size // per_step
        train_items = composition.of_role("train")
        val_items = composition.of_role("val")
        self.train_set = SegmentationSamples(
            [it.sample.image for it in train_items],
            [it.sample.label for it in train_items],
            n_cls,
            augment=config.augment,
            seed=config.seed,
            cache_bytes=config.cache_mb << 20,
        )
        self.val_set = SegmentationSamples(
            [it.sample.image for it in val_items],
            [it.sample.label for it in val_items],
            n_cls,
            scale=config.validation.scale,
        )
        # Every label is read and checked here, before the run folder exists: a bad label
        # fails the start, not epoch 3 (and leaves nothing behind).
        counts, presence = label_statistics(self.train_set.labels, n_cls, self.train_set.images)
        label_statistics(self.val_set.labels, n_cls, self.val_set.images)
        self.class_counts = counts
        weights = resolve_class_weights(config.loss.class_weights, self.ontology, counts, presence)
        self.class_weights = weights
        self.weights = torch.tensor(weights, dtype=torch.float32, device=device)
        self.amp_dtype = _amp_dtype(config, device)

        torch.manual_seed(config.seed)
        self.model = Segmenter(config.segmenter_config(n_cls)).to(device)
        self.model.ontology = self.ontology
        if not resume:
            load_pretrained_encoder(self.model, config.pretrained)
            self.model.to(device)
        self.optimizer = torch.optim.SGD(
            self.model.parameters(),
            lr=config.optimizer.lr,
            momentum=config.optimizer.momentum,
            weight_decay=config.optimizer.weight_decay,
        )
        self.scaler = torch.amp.GradScaler(
            "cuda", enabled=self.amp_dtype == torch.float16 and device.type == "cuda"
        )
        self.sampler = make_sampler(
            config.sampling,
            self.train_set.labels,
            n_cls,
            config.seed,
            env.rank,
            env.world_size,
            in_biome=[it.origin == "in_biome" for it in train_items],
        )
        micro_steps = math.ceil(len(self.sampler) / self.micro_batch)
        self.steps_per_epoch = math.ceil(micro_steps / config.accumulate)
        self.total_steps = self.steps_per_epoch * config.epochs
        self._prefetched: tuple[int, Any] | None = None
        self.workers = resolve_workers(config.workers, device)
        self.start_epoch, self.iteration = 0, 0
        # Where a mid-epoch state left the epoch ``start_epoch``: optimizer steps and
        # micro-batches done, the loss summed so far.
        self.resume_step, self.resume_micro = 0, 0
        self.resume_loss = torch.zeros((), dtype=torch.float64)
        self.stop: StopRequests | None = None
        self.last_images_per_s = 0.0
        self.best_miou: float | None = None
        self.rows: list[dict[str, Any]] = []
        if resume:
            self._restore()
        # Different dropout masks per process; the same initial weights (DDP broadcasts).
        if not resume:
            torch.manual_seed(config.seed * 1_000 + env.rank)
        self.net: torch.nn.Module = self.model
        # Stop requests are agreed on over a CPU (gloo) group: reading the flag back from an
        # NCCL all-reduce would make the host wait for the GPU after every step.
        self._control_group = (
            dist.new_group(backend="gloo") if env.enabled and device.type == "cuda" else None
        )
        if env.enabled:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[device.index] if device.type == "cuda" else None
            )
        self.columns = ["epoch", "iterations", "lr", "train_loss", "val_miou"]
        self.columns += [f"iou_{c}" for c in self.ontology.classes] + ["seconds"]

    # -------------------------------------------------------------- state

    def _restore(self) -> None:
        state = self.run.load_state()
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.start_epoch = int(state["epoch"])
        self.iteration = int(state["iteration"])
        self.resume_step = int(state.get("step_in_epoch", 0))
        self.resume_micro = int(state.get("micro_in_epoch", 0))
        sums = state.get("loss_sum") or [0.0] * len(state["rng"])
        if len(sums) == self.env.world_size:
            self.resume_loss = torch.tensor(float(sums[self.env.rank]), dtype=torch.float64)
        best = state.get("best_miou")
        self.best_miou = None if best is None else float(best)
        rng = state["rng"]
        if len(rng) == self.env.world_size:
            _set_rng_state(rng[self.env.rank], self.device)
        else:  # a different number of processes cannot repeat the old streams anyway
            if self.resume_step:
                raise FewshotError(
                    self.run.state,
                    f"stopped mid-epoch by {len(rng)} processes: resume it with as many",
                )
            torch.manual_seed(self.config.seed * 1_000 + self.env.rank + self.start_epoch)
        self.rows = self.run.read_metrics(self.start_epoch)

    def class_weights_json(self) -> str:
        """``class_weights.json`` of this run."""
        return class_weights_json(
            self.class_weights, self.ontology, self.class_counts, self.config.loss.class_weights
        )

    def _save(self, epoch: int, improved: bool) -> None:
        """The end of an epoch: metrics row, checkpoints, then the state (the commit)."""
        rng = _gather(_rng_state(self.device), self.env)
        if not self.env.main:
            return
        self.run.write_metrics(self.rows, self.columns)
        kill_point_for_tests("metrics", run=self.run.root)
        if improved:
            save_checkpoint(self.model, self.run.best, self.ontology)
        save_checkpoint(self.model, self.run.last, self.ontology)
        kill_point_for_tests("checkpoint", run=self.run.root)
        self._write_state(epoch, rng)
        kill_point_for_tests("state", run=self.run.root)

    def _write_state(
        self,
        epoch: int,
        rng: list[Any],
        step: int = 0,
        micro: int = 0,
        loss_sum: list[float] | None = None,
    ) -> None:
        """``state.pt``: after ``epoch`` complete epochs and ``step`` optimizer steps
        (``micro`` micro-batches; the sampler position is the keys of the shard consumed)
        of the next;
        ``rng`` and ``loss_sum`` (the epoch's loss so far) hold one entry per process.
        """
        self.run.save_state(
            {
                "epoch": epoch,
                "iteration": self.iteration,
                "step_in_epoch": step,
                "micro_in_epoch": micro,
                "sampler_position": min(micro * self.micro_batch, len(self.sampler)),
                "loss_sum": loss_sum or [],
                "best_miou": self.best_miou,
                "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else {},
                "rng": rng,
                "world_size": self.env.world_size,
            }
        )

    def _stop_requested(self) -> bool:
        """Whether a signal asked the run to stop (on any process: all stop together)."""
        asked = self.stop is not None and self.stop.signum is not None
        if not self.env.enabled:
            return asked
        flag = torch.tensor([self.stop.signum if asked else 0])
        dist.all_reduce(flag, op=dist.ReduceOp.MAX, group=self._control_group)
        if flag.item() and self.stop is not None and self.stop.signum is None:
            self.stop.signum = int(flag.item())  # another rank's signal
        return bool(flag.item())

    def _preempt(self, epoch: int, step: int, micro: int, loss_sum: torch.Tensor) -> None:
        """Write the mid-epoch state and stop (every process, at the same iteration)."""
        assert self.stop is not None and self.stop.signum is not None
        rng = _gather(_rng_state(self.device), self.env)
        sums = _gather(float(loss_sum), self.env)
        if self.env.main:
            self._write_state(epoch, rng, step, micro, sums)
        self.env.barrier()
        if self.env.main:
            self._emit(kind="notice", text=f"stopped at iteration {self.iteration}; state saved")
            self.stop.chain()
        raise Preempted(self.stop.signum, str(self.run.root))

    # -------------------------------------------------------------- loop

    def loader(self) -> torch.utils.data.DataLoader:
        workers = self.workers
        return torch.utils.data.DataLoader(
            self.train_set,
            batch_size=self.micro_batch,
            sampler=self.sampler,
            num_workers=workers,
            collate_fn=pad_collate,
            pin_memory=self.device.type == "cuda",
            worker_init_fn=worker_init if workers else None,
            persistent_workers=workers > 0,
            prefetch_factor=2 if workers else None,
            # Its own generator: creating an iterator then draws no number from the global
            # RNG (which drives dropout), so a resumed run's streams match an uninterrupted one.
            generator=torch.Generator().manual_seed(self.config.seed),
            # Workers start from a clean server process, not a fork of this one: a fork
            # taken while OpenCV's or OpenMP's thread pools hold a lock can deadlock the
            # worker (seen here once in a few hundred starts).
            multiprocessing_context=_worker_context() if workers else None,
        )

    def _emit(self, **event: Any) -> None:
        if self.progress is not None and self.env.main:
            self.progress(event)

    def train_epoch(self, loader, epoch: int) -> float:
        """One epoch (or the rest of one a mid-epoch state stopped); returns the mean
        training loss over all processes.

        Raises:
            Preempted: a stop signal arrived; the state after the current step is written.
        """
        # A mid-epoch state of this epoch: continue after its last optimizer step.
        micro, step_in_epoch = 0, 0
        loss_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        if epoch == self.start_epoch and self.resume_micro:
            micro, step_in_epoch = self.resume_micro, self.resume_step
            loss_sum += self.resume_loss.to(self.device)
            self.resume_micro, self.resume_step = 0, 0
            self._prefetched = None
        if self._prefetched is not None and self._prefetched[0] == epoch:
            batches = self._prefetched[1]
        else:
            # The epoch's order is a pure function of (seed, epoch, dataset); the position
            # skips what the stopped run had trained on, without loading it.
            self.sampler.set_epoch(epoch, start=micro * self.micro_batch)
            batches = iter(loader)
        self._prefetched = None
        self.net.train()
        config = self.config
        images = 0
        started = time.perf_counter()
        total_micro = math.ceil(len(self.sampler) / self.micro_batch)
        self.optimizer.zero_grad(set_to_none=True)
        while micro < total_micro:
            batch_images, batch_labels, sizes = next(batches)
            if micro + 1 == total_micro and epoch + 1 < config.epochs:
                # The last batch is in hand: start the workers on the next epoch now, so
                # that they prepare its first batches during this step and validation.
                # (With persistent workers ``iter`` resets this very iterator, which is
                # why the loop counts batches instead of running the iterator dry.)
                self.sampler.set_epoch(epoch + 1)
                self._prefetched = (epoch + 1, iter(loader))
            micro += 1
            boundary = micro % config.accumulate == 0 or micro == total_micro
            x = batch_images.to(self.device, non_blocking=True)
            x = normalise_batch(x, sizes, self.model.config.mean, self.model.config.std)
            y = batch_labels.to(self.device, non_blocking=True).long()
            labelled, counted = self._global_labelled(y)
            sync = (
                contextlib.nullcontext() if boundary or not self.env.enabled else self.net.no_sync()  # type: ignore[operator]
            )
            with sync:
                with _autocast(self.device, self.amp_dtype):
                    logits = self.net(x)
                if counted is not None:
                    counted.wait()
                    labelled = labelled / self.env.world_size
                loss = weighted_cross_entropy(logits, y, self.weights, labelled)
                self.scaler.scale(loss / config.accumulate).backward()
            loss_sum += loss.detach().double()
            images += x.shape[0] * self.env.world_size
            if boundary:
                lr = poly_lr(
                    config.optimizer.lr,
                    config.schedule.min_lr,
                    config.schedule.power,
                    self.iteration,
                    self.total_steps,
                )
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                if config.optimizer.clip_grad_norm is not None:
                    # Unscaled first, so that the norm is the real one under fp16 loss
                    # scaling; after DDP's all-reduce, so every rank clips alike.
                    self.scaler.unscale_(self.optimizer)
                    torch.nn.utils.clip_grad_norm_(
                        self.model.parameters(), config.optimizer.clip_grad_norm
                    )
                self.scaler.step(self.optimizer)
                self.scaler.update()
                self.optimizer.zero_grad(set_to_none=True)
                self.iteration += 1
                step_in_epoch += 1
                elapsed = time.perf_counter() - started
                if self.progress is not None and self.env.main:  # loss.item() syncs a GPU
                    self._emit(
                        kind="step",
                        epoch=epoch + 1,
                        epochs=config.epochs,
                        step=step_in_epoch,
                        steps=self.steps_per_epoch,
                        loss=loss.detach(),
                        lr=lr,
                        images_per_s=images / max(elapsed, 1e-9),
                    )
                kill_point_for_tests("step", self.env.rank, self.run.root)
                if self._stop_requested():
                    self._preempt(epoch, step_in_epoch, micro, loss_sum)
        if self.env.enabled:
            dist.all_reduce(loss_sum)
        self.last_images_per_s = images / max(time.perf_counter() - started, 1e-9)
        return float(loss_sum) / max(micro * self.env.world_size, 1)

    def _global_labelled(self, y: torch.Tensor) -> tuple[torch.Tensor | None, Any]:
        """The labelled pixels of the global micro-batch (summed over processes once the
        returned work is waited for), to normalise the loss by ``count / processes``
        (None on one process: the batch's own count).

        DDP averages gradients over processes, so each process divides its loss sum by
        ``global labelled / processes``: the result is the sum over the global batch divided
        by its labelled pixels, as one process with the whole batch computes. (A mean of
        per-process means would weigh a process with fewer labelled pixels more.) The count
        is summed asynchronously while the forward pass runs.
        """
        if not self.env.enabled:
            return None, None
        count = (y != IGNORE_INDEX).sum().to(torch.float32)
        return count, dist.all_reduce(count, async_op=True)

    def fit(self, stop_after_epoch: int | None, stop: StopRequests | None = None) -> TrainResult:
        """The epoch loop from the restored position; ``stop`` records stop signals."""
        config, env = self.config, self.env
        self.stop = stop
        session_started, session_epochs = time.perf_counter(), 0
        writer = self._tensorboard()
        loader = self.loader()
        val_indices = list(range(env.rank, len(self.val_set), env.world_size))
        epochs_done = self.start_epoch
        for epoch in range(self.start_epoch, config.epochs):
            if stop_after_epoch is not None and epoch >= stop_after_epoch:
                break
            started = time.perf_counter()
            train_loss = self.train_epoch(loader, epoch)
            if not math.isfinite(train_loss):
                raise FewshotError(
                    self.run.root, f"training diverged (loss {train_loss}) in epoch {epoch + 1}"
                )
            matrix = validate(
                self.model,
                self.val_set,
                val_indices,
                config.validation.threshold,
                self.device,
                self.amp_dtype,
            )
            if env.enabled:
                dist.all_reduce(matrix.matrix)
            has_val = len(self.val_set) > 0 and matrix.pixels > 0
            miou = matrix.miou() if has_val else float("nan")
            improved = (not has_val) or (
                math.isfinite(miou) and (self.best_miou is None or miou > self.best_miou)
            )
            if has_val and improved:
                self.best_miou = miou
            row: dict[str, Any] = {
                "epoch": epoch + 1,
                "iterations": self.iteration,
                "lr": self.optimizer.param_groups[0]["lr"],
                "train_loss": train_loss,
                "val_miou": miou if has_val else None,
            }
            for name, value in zip(self.ontology.classes, matrix.iou(), strict=True):
                row[f"iou_{name}"] = None if (not has_val or np.isnan(value)) else float(value)
            row["seconds"] = time.perf_counter() - started
            self.rows.append(row)
            self._save(epoch + 1, improved)
            env.barrier()
            if self._stop_requested():  # a signal during validation: the epoch is saved
                self._emit(kind="notice", text=f"stopped after epoch {epoch + 1}; state saved")
                raise Preempted(self.stop.signum, str(self.run.root))  # type: ignore[union-attr]
            epochs_done = epoch + 1
            if writer is not None:
                writer.add_scalar("train/loss", train_loss, epoch + 1)
                writer.add_scalar("train/lr", row["lr"], epoch + 1)
                if has_val:
                    writer.add_scalar("val/miou", miou, epoch + 1)
                writer.flush()
            session_epochs += 1
            per_epoch = (time.perf_counter() - session_started) / session_epochs
            self._emit(
                kind="epoch",
                epochs=config.epochs,
                images_per_s=self.last_images_per_s,
                eta_s=per_epoch * (config.epochs - epoch - 1),
                **{k: row[k] for k in ("epoch", "train_loss", "val_miou", "lr")},
            )
        if writer is not None:
            writer.close()
        return TrainResult(
            run=self.run.root,
            epochs_done=epochs_done,
            metrics=list(self.rows),
            best_miou=self.best_miou,
            state_dict={k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
        )

    def _tensorboard(self):
        if not self.env.main:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            return None
        return SummaryWriter(str(self.run.tensorboard))
