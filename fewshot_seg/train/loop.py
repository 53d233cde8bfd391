"""The epoch and step loop of ``fewshot train``: SGD + poly decay, weighted CE.

:class:`Trainer` holds one process's share of a run: data, model, optimizer, the epoch
loop, the training state. :func:`fewshot_seg.train.start.train_run` is the entry point.

Exact resume: the sampler and the augmentation are seeded by (seed, epoch, index); the
training state (:mod:`fewshot_seg.train.checkpointing`) is saved after each epoch. A run
killed at any point and resumed therefore ends with the same weights as an uninterrupted
one (bit-identical on the CPU).

Multi-GPU / multi-node (:mod:`fewshot_seg.train.distributed`): each process trains on its
shard (:class:`~fewshot_seg.train.data.EpochSampler`), gradients are averaged by DDP,
validation confusion matrices are summed, and only rank 0 writes. ``batch_size`` is the
effective batch: micro-batch x ``accumulate`` x processes (docs/training.md).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.model.io import CheckpointScale, save_checkpoint
from fewshot_seg.train.checkpointing import ResumePoint, resume_point, rng_state, set_rng_state
from fewshot_seg.train.class_weights import class_weights_json
from fewshot_seg.train.composition import Composition
from fewshot_seg.train.config import TrainConfig
from fewshot_seg.train.data import normalise_batch, resolve_workers
from fewshot_seg.train.distributed import Distributed, gather, global_denominator
from fewshot_seg.train.loss import loss_denominator, training_loss
from fewshot_seg.train.preemption import Preempted, StopRequests, kill_point_for_tests
from fewshot_seg.train.sampling import make_sampler
from fewshot_seg.train.schedule import poly_lr
from fewshot_seg.train.trainer_setup import (
    build_model,
    micro_batch_size,
    read_training_data,
    training_loader,
    wrap_for_processes,
)
from fewshot_seg.train.validation import (
    EpochScore,
    amp_dtype,
    autocast,
    metrics_columns,
    metrics_row,
    score_epoch,
)

ProgressCallback = Callable[[dict[str, Any]], None]


@dataclass
class TrainResult:
    """What a finished (or capped) training call leaves, for callers and tests."""

    run: Path
    epochs_done: int
    metrics: list[dict[str, Any]]
    best_miou: float | None
    state_dict: dict[str, torch.Tensor] = field(repr=False, default_factory=dict)


class Trainer:
    """One process's share of a run: data, model, optimizer, the epoch loop, the state.

    :func:`~fewshot_seg.train.start.train_run` is the entry point; the benchmark drives a
    Trainer directly.
    """

    def __init__(
        self,
        config: TrainConfig,
        composition: Composition,
        run: RunFolder,
        env: Distributed,
        device: torch.device,
        *,
        resume: bool,
        progress: ProgressCallback | None = None,
    ) -> None:
        """Read the data and build the model, optimizer and sampler of one process.

        Args:
            config: the training config.
            composition: what to train and validate on.
            run: the run folder (read with ``resume``; written by :meth:`fit` on rank 0).
            env: this process's place in the process group.
            device: where it trains.
            resume: restore the weights, optimizer and position from the run's state
                (else the encoder starts from ``config.pretrained``).
            progress: receives the events (rank 0), see ``train_run``.

        Raises:
            FewshotError: a batch size the processes cannot share, bad labels or weights,
                a mid-epoch state of another number of processes.
        """
        self.config, self.composition, self.run, self.env = config, composition, run, env
        self.device, self.resume, self.progress = device, resume, progress
        self.ontology = composition.ontology
        self.micro_batch = micro_batch_size(config, env)
        train_items = composition.of_role("train")
        data = read_training_data(config, composition, device)
        self.train_set, self.val_set = data.train_set, data.val_set
        self.class_counts, self.class_weights = data.class_counts, data.class_weights
        self.weights = data.weights
        self.amp_dtype = amp_dtype(config, device)
        self.model, self.optimizer, self.scaler = build_model(
            config, self.ontology, device=device, amp=self.amp_dtype, pretrained=not resume
        )
        self.sampler = make_sampler(
            config.sampling,
            self.train_set.labels,
            num_classes=self.ontology.num_classes,
            seed=config.seed,
            rank=env.rank,
            world_size=env.world_size,
            in_biome=[it.origin == "in_biome" for it in train_items],
        )
        micro_steps = math.ceil(len(self.sampler) / self.micro_batch)
        self.steps_per_epoch = math.ceil(micro_steps / config.accumulate)
        self.total_steps = self.steps_per_epoch * config.epochs
        self._prefetched: tuple[int, Any] | None = None
        self.workers = resolve_workers(config.workers, device)
        self.stop: StopRequests | None = None
        self.last_images_per_s = 0.0
        # Where the run continues; a mid-epoch state also says how far into the epoch.
        self.resumed = ResumePoint()
        self.start_epoch, self.iteration = 0, 0
        self.best_miou: float | None = None
        if resume:
            self._restore()
        else:
            # Different dropout masks per process; the same initial weights (DDP broadcasts).
            torch.manual_seed(config.seed * 1_000 + env.rank)
        self.rows: list[dict[str, Any]] = self.run.read_metrics(self.start_epoch) if resume else []
        self.net, self._control_group = wrap_for_processes(self.model, env, device)
        self.columns = metrics_columns(self.ontology.classes)

    # -------------------------------------------------------------- state

    def _restore(self) -> None:
        """Weights, optimizer, scaler, position and RNG states from the run's state."""
        state = self.run.load_state()
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.resumed = resume_point(state, self.env.rank, self.env.world_size)
        self.start_epoch, self.iteration = self.resumed.epoch, self.resumed.iteration
        self.best_miou = self.resumed.best_miou
        rng = state["rng"]
        if len(rng) == self.env.world_size:
            set_rng_state(rng[self.env.rank], self.device)
        else:  # a different number of processes cannot repeat the old streams anyway
            if self.resumed.step:
                raise FewshotError(
                    self.run.state,
                    f"stopped mid-epoch by {len(rng)} processes: resume it with as many",
                )
            torch.manual_seed(self.config.seed * 1_000 + self.env.rank + self.start_epoch)

    def class_weights_json(self) -> str:
        """``class_weights.json`` of this run."""
        method = self.config.loss.class_weights
        return class_weights_json(
            self.class_weights, self.ontology, self.class_counts, method=method
        )

    def _save(self, epoch: int, *, improved: bool) -> None:
        """The end of an epoch: metrics row, checkpoints, then the state (the commit)."""
        rng = gather(rng_state(self.device), self.env)
        if not self.env.main:
            return
        self.run.write_metrics(self.rows, self.columns)
        kill_point_for_tests("metrics", run=self.run.root)
        # The sizes the weights see: inference resizes to the validation one by default.
        scale = CheckpointScale(self.config.augment.scale, self.config.validation.scale)
        if improved:
            save_checkpoint(self.model, self.run.best, ontology=self.ontology, scale=scale)
        save_checkpoint(self.model, self.run.last, ontology=self.ontology, scale=scale)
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
        """Write ``state.pt``: after ``epoch`` complete epochs and ``step`` optimizer steps.

        ``micro`` micro-batches of the next epoch are done (the sampler position is the keys
        of the shard consumed); ``rng`` and ``loss_sum`` (the epoch's loss so far) hold one
        entry per process.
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
        signum = self.stop.signum if self.stop is not None else None
        asked = signum is not None
        if not self.env.enabled:
            return asked
        flag = torch.tensor([signum if signum is not None else 0])
        dist.all_reduce(flag, op=dist.ReduceOp.MAX, group=self._control_group)
        if flag.item() and self.stop is not None and self.stop.signum is None:
            self.stop.signum = int(flag.item())  # another rank's signal
        return bool(flag.item())

    def _preempt(self, epoch: int, step: int, micro: int, loss_sum: torch.Tensor) -> None:
        """Write the mid-epoch state and stop (every process, at the same iteration)."""
        assert self.stop is not None and self.stop.signum is not None
        rng = gather(rng_state(self.device), self.env)
        sums = gather(float(loss_sum), self.env)
        if self.env.main:
            self._write_state(epoch, rng, step, micro, sums)
        self.env.barrier()
        if self.env.main:
            self._emit(kind="notice", text=f"stopped at iteration {self.iteration}; state saved")
            self.stop.chain()
        raise Preempted(self.stop.signum, str(self.run.root))

    # -------------------------------------------------------------- loop

    def loader(self) -> torch.utils.data.DataLoader:
        """The training loader: micro-batches in the sampler's order."""
        return training_loader(
            self.train_set,
            self.sampler,
            micro_batch=self.micro_batch,
            workers=self.workers,
            device=self.device,
            config=self.config,
        )

    def _emit(self, **event: Any) -> None:
        if self.progress is not None and self.env.main:
            self.progress(event)

    def _start_epoch(
        self, loader: torch.utils.data.DataLoader, epoch: int
    ) -> tuple[int, int, torch.Tensor, Any]:
        """Where the epoch starts and its batches.

        Returns:
            ``(micro, step, loss_sum, batches)``: micro-batches and optimizer steps done
            (those of a mid-epoch state of this epoch), the loss summed over them, the
            iterator of the rest.
        """
        micro, step_in_epoch = 0, 0
        loss_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        resumed = self.resumed
        if epoch == self.start_epoch and resumed.micro:
            # A mid-epoch state of this epoch: continue after its last optimizer step.
            micro, step_in_epoch = resumed.micro, resumed.step
            loss_sum += resumed.loss.to(self.device)
            resumed.micro, resumed.step = 0, 0
            self._prefetched = None
        if self._prefetched is not None and self._prefetched[0] == epoch:
            batches = self._prefetched[1]
        else:
            # The epoch's order is a pure function of (seed, epoch, dataset); the position
            # skips what the stopped run had trained on, without loading it.
            self.sampler.set_epoch(epoch, start=micro * self.micro_batch)
            batches = iter(loader)
        self._prefetched = None
        return micro, step_in_epoch, loss_sum, batches

    def _forward_backward(
        self, batch: tuple[torch.Tensor, torch.Tensor, Any], *, boundary: bool
    ) -> tuple[torch.Tensor, int]:
        """Forward and backward one micro-batch (gradients all-reduced at ``boundary``).

        Returns:
            the 0-d loss and the images in the global micro-batch.
        """
        batch_images, batch_labels, sizes = batch
        x = batch_images.to(self.device, non_blocking=True)
        x = normalise_batch(x, sizes, mean=self.model.config.mean, std=self.model.config.std)
        y = batch_labels.to(self.device, non_blocking=True).long()
        normalise_by = self.config.loss.normalise_by
        denominator = loss_denominator(y, self.weights, normalise_by)
        summed, pending = global_denominator(denominator, self.env)
        sync = (
            contextlib.nullcontext() if boundary or not self.env.enabled else self.net.no_sync()  # type: ignore[operator]
        )
        with sync:
            with autocast(self.device, self.amp_dtype):
                logits = self.net(x)
            if summed is not None:
                pending.wait()
                denominator = summed / self.env.world_size
            loss = training_loss(
                logits,
                y,
                self.weights,
                denominator=denominator,
                normalise_by=normalise_by,
                lovasz_weight=self.config.loss.lovasz_weight,
            )
            self.scaler.scale(loss / self.config.accumulate).backward()
        return loss, x.shape[0] * self.env.world_size

    def _optimizer_step(self) -> float:
        """One SGD step at the poly schedule's learning rate (which it returns)."""
        config = self.config
        lr = poly_lr(
            config.optimizer.lr,
            min_lr=config.schedule.min_lr,
            power=config.schedule.power,
            iteration=self.iteration,
            total=self.total_steps,
        )
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        if config.optimizer.clip_grad_norm is not None:
            # Unscaled first, so that the norm is the real one under fp16 loss
            # scaling; after DDP's all-reduce, so every rank clips alike.
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), config.optimizer.clip_grad_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        self.iteration += 1
        return lr

    def train_epoch(self, loader: torch.utils.data.DataLoader, epoch: int) -> float:
        """One epoch (or the rest of one a mid-epoch state stopped).

        Returns:
            the mean training loss over all processes.

        Raises:
            Preempted: a stop signal arrived; the state after the current step is written.
        """
        micro, step_in_epoch, loss_sum, batches = self._start_epoch(loader, epoch)
        self.net.train()
        config = self.config
        images = 0
        started = time.perf_counter()
        total_micro = math.ceil(len(self.sampler) / self.micro_batch)
        self.optimizer.zero_grad(set_to_none=True)
        while micro < total_micro:
            batch = next(batches)
            if micro + 1 == total_micro and epoch + 1 < config.epochs:
                # The last batch is in hand: start the workers on the next epoch now, so
                # that they prepare its first batches during this step and validation.
                # (With persistent workers ``iter`` resets this very iterator, which is
                # why the loop counts batches instead of running the iterator dry.)
                self.sampler.set_epoch(epoch + 1)
                self._prefetched = (epoch + 1, iter(loader))
            micro += 1
            boundary = micro % config.accumulate == 0 or micro == total_micro
            loss, batch_images = self._forward_backward(batch, boundary=boundary)
            loss_sum += loss.detach().double()
            images += batch_images
            if boundary:
                lr = self._optimizer_step()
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

    def _end_epoch(
        self, epoch: int, train_loss: float, val_indices: list[int], started: float
    ) -> tuple[dict[str, Any], EpochScore]:
        """Validate (if the interval says so), append the metrics row and save (every process).

        Returns: the epoch's metrics row and its validation score.

        Raises:
            FewshotError: the loss diverged.
            Preempted: a signal arrived during validation (the epoch is saved first).
        """
        if not math.isfinite(train_loss):
            raise FewshotError(
                self.run.root, f"training diverged (loss {train_loss}) in epoch {epoch + 1}"
            )
        score: EpochScore = score_epoch(
            self.model,
            self.val_set,
            val_indices,
            config=self.config,
            device=self.device,
            amp=self.amp_dtype,
            env=self.env,
            epoch=epoch + 1,
        )
        improved = score.improves(self.best_miou)
        if score.has_val and improved:
            self.best_miou = score.miou
        lr = self.optimizer.param_groups[0]["lr"]
        row = metrics_row(epoch + 1, self.iteration, lr, train_loss, score, self.ontology.classes)
        row["seconds"] = time.perf_counter() - started
        self.rows.append(row)
        self._save(epoch + 1, improved=improved)
        self.env.barrier()
        if self._stop_requested():  # a signal during validation: the epoch is saved
            self._emit(kind="notice", text=f"stopped after epoch {epoch + 1}; state saved")
            # Every process has a StopRequests (start.py), and a True answer leaves the signal
            # in it (another rank's copied in).
            assert self.stop is not None and self.stop.signum is not None
            raise Preempted(self.stop.signum, str(self.run.root))
        return row, score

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
            row, score = self._end_epoch(epoch, train_loss, val_indices, started)
            epochs_done = epoch + 1
            if writer is not None:
                writer.add_scalar("train/loss", train_loss, epoch + 1)
                writer.add_scalar("train/lr", row["lr"], epoch + 1)
                if score.has_val:
                    writer.add_scalar("val/miou", score.miou, epoch + 1)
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
