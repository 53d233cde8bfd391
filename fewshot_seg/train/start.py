"""Starting and resuming a training run in its run folder: :func:`train_run`.

The run folder (docs/formats.md, "Checkpoints"; :mod:`fewshot_seg.formats.run_folder`) is
created only once everything that can fail on bad input (data, weights) has been read: a
bad label leaves nothing behind. A resumed run reads its config and composition back from
the folder, so a requeued job can always pass the same arguments.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology, ontology_from_dict
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.model.io import read_checkpoint_document
from fewshot_seg.train.composition import Composition
from fewshot_seg.train.config import TrainConfig, load_train_config
from fewshot_seg.train.distributed import init_distributed
from fewshot_seg.train.loop import ProgressCallback, Trainer, TrainResult
from fewshot_seg.train.preemption import StopRequests, kill_point_for_tests


def _ontology_of_run(run: RunFolder) -> Ontology:
    """The run's ontology: its checkpoint's, or that of its first dataset.

    A run stopped in its first epoch has no checkpoint yet.
    """
    if run.last.is_file():
        document = read_checkpoint_document(run.last)
        return ontology_from_dict(document["ontology"], run.last)
    from fewshot_seg.formats.dataset import read_dataset

    frame = pd.read_csv(run.composition, dtype=str, keep_default_na=False)
    if frame.empty or "dataset" not in frame.columns:
        raise FewshotError(run.composition, "no samples")
    return read_dataset(frame["dataset"].iloc[0]).ontology


def check_scale(config: TrainConfig, images: list[Path]) -> str | None:
    """A warning when ``augment.scale`` shrinks the training images more than 4x.

    A tiny config on real images trains on thumbnails. The size is the median of up to 16
    image headers.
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


def _emitter(progress: ProgressCallback | None) -> Callable[..., None]:
    """``emit(**event)``: to ``progress``, or warnings as Python warnings without one."""

    def emit(**event: Any) -> None:
        if progress is not None:
            progress(event)
        elif event.get("kind") == "warning":
            warnings.warn(event["text"], stacklevel=3)

    return emit


def _run_inputs(
    run: RunFolder,
    config: TrainConfig | None,
    composition: Composition | None,
    *,
    existing: bool,
    resume: bool,
) -> tuple[TrainConfig, Composition, bool]:
    """The run's config and composition (read back from an existing run folder).

    Returns:
        ``(config, composition, restore)``: ``restore`` when a training state is to be
        loaded.
    """
    if existing:
        # The weights come from the state: a pretrained file need not exist any more.
        restore = run.state.is_file()
        config = load_train_config(run.config, check_files=not restore)
        return config, run.read_composition(_ontology_of_run(run)), restore
    if config is None or composition is None:
        if resume:
            raise FewshotError(run.state, "nothing to resume: no training state in this run")
        raise ValueError("a new run needs a config and a composition")
    return config, composition, False


def _open_run_folder(
    stack: contextlib.ExitStack,
    run: RunFolder,
    trainer: Trainer,
    *,
    existing: bool,
    overwrite: bool,
) -> None:
    """Rank 0 locks an existing run folder or creates a new one with its config files."""
    if existing:
        stack.enter_context(run.locked())
    else:
        files = {
            run.config.name: yaml.safe_dump(trainer.config.to_dict(), sort_keys=False),
            run.composition.name: trainer.composition.to_csv(),
            run.class_weights.name: trainer.class_weights_json(),
        }
        stack.enter_context(run.create(files, overwrite=overwrite))
    kill_point_for_tests("created", run=run.root)


def train_run(
    out: str | os.PathLike[str],
    config: TrainConfig | None = None,
    composition: Composition | None = None,
    *,
    resume: bool = False,
    epochs: int | None = None,
    stop_after_epoch: int | None = None,
    progress: ProgressCallback | None = None,
    overwrite: bool = False,
) -> TrainResult:
    """Train (or resume) a run into the folder ``out``.

    Args:
        out: the run folder (see :mod:`fewshot_seg.formats.run_folder`).
        config: the training config. With ``resume`` and a run folder it comes from the
            folder (and may be None); without a folder ``resume`` starts the run from it,
            so that a requeued job can always pass the same arguments.
        composition: what to train on (as ``config``).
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
    config, composition, restore = _run_inputs(
        run, config, composition, existing=existing, resume=resume
    )
    refuse_output_inside_inputs(run.root, sorted({item.dataset for item in composition.items}))
    if not existing:
        run.check_new(overwrite=overwrite)
    if epochs is not None:
        config = config.model_copy(update={"epochs": int(epochs)})
    env, device = init_distributed(config.device)
    # Everything that can fail on bad input (data, weights) happens before the first write.
    trainer = Trainer(config, composition, run, env, device, resume=restore, progress=progress)
    if env.main:
        warning = check_scale(config, trainer.train_set.images)
        if warning:
            emit(kind="warning", text=warning)
        if resume and not restore:
            where = "no run folder yet" if not existing else "no training state yet"
            emit(kind="notice", text=f"{run.root}: {where}: starting from the beginning")
    with contextlib.ExitStack() as stack:
        env.barrier()
        if env.main:
            _open_run_folder(stack, run, trainer, existing=existing, overwrite=overwrite)
        env.barrier()
        stop = stack.enter_context(StopRequests())
        return trainer.fit(stop_after_epoch, stop)
