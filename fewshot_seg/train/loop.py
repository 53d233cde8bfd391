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
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from fewshot_seg.atomic import atomic_write_text
from fewshot_seg.devices import select_device
from fewshot_seg.errors import FewshotError
from fewshot_seg.evaluate.metric import ConfusionMatrix
from fewshot_seg.model.io import read_checkpoint_document, save_checkpoint
from fewshot_seg.model.segmenter import Segmenter
from fewshot_seg.model.weights import load_pretrained_encoder
from fewshot_seg.ontology import Ontology, ontology_from_dict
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
from fewshot_seg.train.run_folder import RunFolder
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
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return Distributed(rank, world, local_rank), device


def poly_lr(base: float, min_lr: float, power: float, iteration: int, total: int) -> float:
    """mmsegmentation's PolyLR: ``(base - min) * (1 - it / total) ** power + min``."""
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
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _gather(value: Any, env: Distributed) -> list[Any]:
    if not env.enabled:
        return [value]
    out: list[Any] = [None] * env.world_size
    dist.all_gather_object(out, value)
    return out


def _ontology_of_run(run: RunFolder) -> Ontology:
    document = read_checkpoint_document(run.last)
    return ontology_from_dict(document["ontology"], run.last)


def train_run(
    out: str | os.PathLike[str],
    config: TrainConfig | None = None,
    composition: Composition | None = None,
    resume: bool = False,
    epochs: int | None = None,
    stop_after_epoch: int | None = None,
    progress: ProgressCallback | None = None,
) -> TrainResult:
    """Train (or resume) a run into the folder ``out``.

    Args:
        out: the run folder (see :mod:`fewshot_seg.train.run_folder`).
        config, composition: what to train on; with ``resume`` both come from the run folder.
        resume: continue from ``checkpoints/state.pt``.
        epochs: override the config's number of epochs (the schedule follows it).
        stop_after_epoch: return after this many epochs without changing the schedule, as a
            run stopped there would (the run can be resumed).
        progress: called on rank 0 after every optimizer step and epoch with a dict
            (``epoch``, ``epochs``, ``step``, ``steps``, ``loss``, ``lr``, ``images_per_s``).

    Raises:
        FewshotError: existing run folder without ``resume``, nothing to resume, bad data.
    """
    run = RunFolder(out)
    if resume:
        if not run.state.is_file():
            raise FewshotError(run.state, "nothing to resume: no training state in this run")
        # The weights come from the state: a pretrained file need not exist any more.
        config = load_train_config(run.config, check_files=False)
        ontology = _ontology_of_run(run)
        composition = run.read_composition(ontology)
    elif config is None or composition is None:
        raise ValueError("a new run needs a config and a composition")
    if epochs is not None:
        config.epochs = int(epochs)
    if not resume and run.root.exists() and (not run.root.is_dir() or any(run.root.iterdir())):
        raise FewshotError(run.root, "already exists (use --resume to continue that run)")
    env, device = init_distributed(config.device)
    # Everything that can fail on bad input (data, weights) happens before the first write.
    trainer = Trainer(config, composition, run, env, device, resume, progress)
    if not resume:
        env.barrier()
        if env.main:
            run.create()
            run.write_config(config.to_dict())
            atomic_write_text(run.composition, composition.to_csv())
        env.barrier()
    return trainer.fit(stop_after_epoch)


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
        counts, presence = label_statistics(self.train_set.labels, n_cls)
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
            config.sampling, self.train_set.labels, n_cls, config.seed, env.rank, env.world_size
        )
        micro_steps = math.ceil(len(self.sampler) / self.micro_batch)
        self.steps_per_epoch = math.ceil(micro_steps / config.accumulate)
        self.total_steps = self.steps_per_epoch * config.epochs
        self._prefetched: tuple[int, Any] | None = None
        self.workers = resolve_workers(config.workers, device)
        self.start_epoch, self.iteration = 0, 0
        self.best_miou: float | None = None
        self.rows: list[dict[str, Any]] = []
        if resume:
            self._restore()
        # Different dropout masks per process; the same initial weights (DDP broadcasts).
        if not resume:
            torch.manual_seed(config.seed * 1_000 + env.rank)
        self.net: torch.nn.Module = self.model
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
        best = state.get("best_miou")
        self.best_miou = None if best is None else float(best)
        rng = state["rng"]
        if len(rng) == self.env.world_size:
            _set_rng_state(rng[self.env.rank], self.device)
        else:  # a different number of processes cannot repeat the old streams anyway
            torch.manual_seed(self.config.seed * 1_000 + self.env.rank + self.start_epoch)
        self.rows = self.run.read_metrics(self.start_epoch)

    def _save(self, epoch: int, improved: bool) -> None:
        rng = _gather(_rng_state(self.device), self.env)
        if not self.env.main:
            return
        self.run.write_metrics(self.rows, self.columns)
        if improved:
            save_checkpoint(self.model, self.run.best, self.ontology)
        save_checkpoint(self.model, self.run.last, self.ontology)
        self.run.save_state(
            {
                "epoch": epoch,
                "iteration": self.iteration,
                "best_miou": self.best_miou,
                "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else {},
                "rng": rng,
                "world_size": self.env.world_size,
            }
        )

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
        """One epoch; returns the mean training loss over all processes."""
        if self._prefetched is not None and self._prefetched[0] == epoch:
            batches = self._prefetched[1]
        else:
            self.sampler.set_epoch(epoch)
            batches = iter(loader)
        self._prefetched = None
        self.net.train()
        config = self.config
        loss_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        micro = 0
        images = 0
        started = time.perf_counter()
        total_micro = math.ceil(len(self.sampler) / self.micro_batch)
        step_in_epoch = 0
        self.optimizer.zero_grad(set_to_none=True)
        for _ in range(total_micro):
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
            sync = (
                contextlib.nullcontext() if boundary or not self.env.enabled else self.net.no_sync()  # type: ignore[operator]
            )
            with sync:
                with _autocast(self.device, self.amp_dtype):
                    logits = self.net(x)
                loss = weighted_cross_entropy(logits, y, self.weights)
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
                        loss=float(loss.detach()),
                        lr=lr,
                        images_per_s=images / max(elapsed, 1e-9),
                    )
        if self.env.enabled:
            dist.all_reduce(loss_sum)
        return float(loss_sum) / max(micro * self.env.world_size, 1)

    def fit(self, stop_after_epoch: int | None) -> TrainResult:
        config, env = self.config, self.env
        if env.main and not self.resume:
            atomic_write_text(
                self.run.class_weights,
                class_weights_json(
                    self.class_weights, self.ontology, self.class_counts, config.loss.class_weights
                ),
            )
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
            epochs_done = epoch + 1
            if writer is not None:
                writer.add_scalar("train/loss", train_loss, epoch + 1)
                writer.add_scalar("train/lr", row["lr"], epoch + 1)
                if has_val:
                    writer.add_scalar("val/miou", miou, epoch + 1)
                writer.flush()
            self._emit(kind="epoch", **{k: row[k] for k in ("epoch", "train_loss", "val_miou")})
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
