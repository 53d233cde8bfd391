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

from fewshot_seg.core.atomic import atomic_write_text, refuse_output_inside_inputs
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


#: Training warns when ``augment.scale`` shrinks the images this many times or more.
SHRINK_WARNING = 8.0

#: ``augment.scale`` of ``configs/train/cpu.yaml``, sized for real images on a CPU: about a
#: quarter of YCOR's 1024x544 (4.25x), so that config never draws the warning there.
CPU_SCALE = (256, 128)


def check_scale(config: TrainConfig, images: list[Path]) -> str | None:
    """A warning when ``augment.scale`` shrinks the training images 8x or more.

    A tiny config on real images trains on thumbnails (the `tiny` config's 32x32 shrinks
    YCOR 32x); the `cpu` config's quarter size is meant. The size is the median of up to 16
    image headers. The advice names the `cpu` config only to a config that shrinks more than
    it would, and otherwise the scale of a quarter of the images' size.
    """
    from fewshot_seg.formats.images import image_size

    if config.augment.scale is None or not images:
        return None
    picked = images[:: max(1, len(images) // 16)][:16]
    sizes = np.array([image_size(p) for p in picked], dtype=np.float64)  # (N, 2) w, h
    width, height = np.median(sizes, axis=0)
    long_edge, short_edge = max(config.augment.scale), min(config.augment.scale)
    factor = min(long_edge / max(width, height), short_edge / min(width, height))
    if 1 / factor < SHRINK_WARNING:
        return None
    to = f"{round(width * factor)}x{round(height * factor)}"
    quarter = f"[{round(width / 4)}, {round(height / 4)}]"
    advice = f"--set augment.scale={quarter} (a quarter of their size)"
    if long_edge < max(CPU_SCALE):
        advice = f"for real images on a CPU use the 'cpu' config, or {advice}"
    return (
        f"augment.scale {list(config.augment.scale)} shrinks the {width:.0f}x{height:.0f} "
        f"training images {1 / factor:.0f}x (to about {to}); {advice}"
    )


#: Keys of the training config that a resumed run may change when the command names them
#: (``--epochs``, ``--set KEY=...``): how long it trains (the schedule follows) and where and
#: how fast it loads. The change is applied and recorded in the run's ``config.yaml``; any
#: other difference is refused (it would make the rest of the run another run).
RESUME_MAY_CHANGE = ("epochs", "workers", "cache_mb", "device")


def _flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{path}."))
        else:
            flat[path] = value
    return flat


def _refuse_change(run: RunFolder, what: str, kept: Any, given: Any) -> FewshotError:
    return FewshotError(
        run.config,
        f"--resume: {what} is {kept} in this run, {given} in the command: a resumed run "
        "trains what it started with (start another run with another --out, or --overwrite)",
    )


def resume_changes(
    run: RunFolder,
    command: TrainConfig,
    named: set[str],
    *,
    composition: Composition | None = None,
    config_name: str = "CONFIG",
) -> dict[str, Any]:
    """Check a resumed command against the run it continues; the changes it may make.

    Args:
        run: the existing run folder (its ``config.yaml`` and ``composition.csv``).
        command: the config the command gives (CONFIG, ``--set``, ``--epochs`` applied).
        named: the keys the command names itself (``epochs`` for ``--epochs``, each
            ``--set`` key); only those of :data:`RESUME_MAY_CHANGE` may change, and only so.
        composition: what the command's ``--data`` / ``--in-biome`` / ``--shots`` compose
            (None: it gives no data, and the run's is kept).
        config_name: how the command named CONFIG, for the message.

    Returns:
        ``{key: value}`` of the :data:`RESUME_MAY_CHANGE` keys the command changes.

    Raises:
        FewshotError: naming the first setting or data the command changes otherwise, with
            the run's value and the command's.
    """
    kept = _flatten(load_train_config(run.config, check_files=False).to_dict())
    given = _flatten(command.to_dict())
    changes: dict[str, Any] = {}
    for key in sorted(set(kept) | set(given)):
        old, new = kept.get(key), given.get(key)
        if old == new:
            continue
        if key in RESUME_MAY_CHANGE:
            if key in named:
                changes[key] = new
            continue
        source = f"--set {key}" if key in named else f"{key} (of {config_name})"
        raise _refuse_change(run, source, _show(old), _show(new))
    if composition is not None:
        _check_same_data(run, composition)
    return changes


def _show(value: Any) -> str:
    """A config value as a person types it: ``0.05``, ``[128, 128]``, ``unset``."""
    if value is None:
        return "unset"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return str(value)


def _data_summary(composition: Composition) -> tuple[list[str], str | None, int | None]:
    """(``--data`` folders, ``--in-biome`` folder, ``--shots``) a composition was made of."""
    outside = [i.dataset for i in composition.items if i.origin == "out_of_biome"]
    inside = [i.dataset for i in composition.items if i.origin == "in_biome"]
    data = [str(Path(d).resolve()) for d in dict.fromkeys(outside)]
    in_biome = str(Path(inside[0]).resolve()) if inside else None
    return data, in_biome, (len(inside) if inside else None)


def _check_same_data(run: RunFolder, composition: Composition) -> None:
    """Refuse a command whose data is not the run's: ``--data``, ``--in-biome``, ``--shots``."""
    recorded = run.read_composition(_ontology_of_run(run))
    (data, in_biome, shots), (data_now, in_biome_now, shots_now) = (
        _data_summary(recorded),
        _data_summary(composition),
    )
    for what, old, new in (
        ("--data", data, data_now),
        ("--in-biome", in_biome, in_biome_now),
        ("--shots", shots, shots_now),
    ):
        if old != new:
            show = (
                (lambda v: " ".join(v) or "none") if what == "--data" else (lambda v: v or "none")
            )
            raise _refuse_change(run, what, show(old), show(new))

    def rows(c: Composition) -> list[tuple[str, str, str, str]]:
        return [(i.role, i.origin, str(Path(i.dataset).resolve()), i.sample.id) for i in c.items]

    if rows(recorded) != rows(composition):
        raise FewshotError(
            run.composition,
            "--resume: the samples the command's data gives differ from the run's "
            "composition.csv (a dataset changed since the run started): start another run",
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
    """Rank 0 locks an existing run folder or creates a new one with its config files.

    A resumed run whose epochs (or loading) the command changed records the change in its
    ``config.yaml``, once it holds the lock, so that the folder says what it trains.
    """
    if existing:
        stack.enter_context(run.locked())
        text = yaml.safe_dump(trainer.config.to_dict(), sort_keys=False)
        if load_train_config(run.config, check_files=False).to_dict() != trainer.config.to_dict():
            atomic_write_text(run.config, text)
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
    changes: dict[str, Any] | None = None,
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
        epochs: override the config's number of epochs (the schedule follows it); on a
            resumed run the change is recorded in its ``config.yaml``.
        changes: other keys of :data:`RESUME_MAY_CHANGE` to change (``{"workers": 0}``),
            recorded the same way (:func:`resume_changes` checks a command for them).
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
    run = RunFolder(Path(out))  # RunFolder takes str | Path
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
    update = dict(changes or {})
    if epochs is not None:
        update["epochs"] = int(epochs)
    unknown = sorted(set(update) - set(RESUME_MAY_CHANGE))
    if unknown:
        raise ValueError(f"train_run cannot change {', '.join(unknown)}")
    before = config.to_dict()
    if update:
        config = config.model_copy(update=update)
    applied = {k: (before[k], v) for k, v in update.items() if existing and before[k] != v}
    env, device = init_distributed(config.device)
    # Everything that can fail on bad input (data, weights) happens before the first write.
    trainer = Trainer(config, composition, run, env, device, resume=restore, progress=progress)
    if env.main:
        # Said when the run starts; a resumed run was warned then and cannot change it.
        warning = None if restore else check_scale(config, trainer.train_set.images)
        if warning:
            emit(kind="warning", text=warning)
        if resume and not restore:
            where = "no run folder yet" if not existing else "no training state yet"
            emit(kind="notice", text=f"{run.root}: {where}: starting from the beginning")
    with contextlib.ExitStack() as stack:
        env.barrier()
        if env.main:
            _open_run_folder(stack, run, trainer, existing=existing, overwrite=overwrite)
            for key, (old, new) in applied.items():
                emit(
                    kind="notice",
                    text=f"{run.config}: --resume: {key} {_show(old)} -> {_show(new)} "
                    "(recorded here)",
                )
        env.barrier()
        stop = stack.enter_context(StopRequests())
        return trainer.fit(stop_after_epoch, stop)
