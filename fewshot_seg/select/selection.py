"""``fewshot select``: rank the frames of a drive and write the batch worth labelling next.

One forward pass per frame gives the prediction signals and the embedding; reverses come
from the poses, interventions from a CSV or the log's events; novelty compares embeddings
with those of the training images. Only the picked frames are run a second time, at their
stored size, for the pre-annotations.

Output folder (written atomically)::

    DIR/
      selection.csv       rank, frame, stamp_ns, every signal, score, reason, why
      signals.parquet     the same columns for every frame of the source
      images/<frame>      the picked images, copied byte for byte
      images/<stem>.json  LabelMe pre-annotations beside each image
      annotations.xml     CVAT for images 1.1 pre-annotations of the picked images
      preview.png         contact sheet: each pick with its rank and reason
      select.yaml         source, checkpoint, budget, gap, config, reverses, interventions
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import torch

from fewshot_seg.core.atomic import atomic_directory, check_destination, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.selection_folder import write_select_yaml
from fewshot_seg.select.frames import FrameSource, camera_truth, read_source
from fewshot_seg.select.novelty import novelty
from fewshot_seg.select.ranking import SIGNALS, SelectConfig, combined_score, why
from fewshot_seg.select.signals import (
    balanced_entropy,
    entropy_by_class,
    layout_embedding,
    prediction_signals,
    reverse_events,
    strided_softmax,
    window_before,
)

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Ontology
    from fewshot_seg.evaluate.inference import Predictor

ProgressCallback = Callable[[str, int, int], None]


@dataclass(frozen=True)
class SelectOptions:
    """Options of :func:`select_frames` (the CLI's flags).

    Attributes:
        budget: the number of frames to pick.
        camera: the log camera (default: the first).
        interventions: a CSV with a ``stamp_ns`` column (added to the log's own events).
        min_gap_s: seconds between any two picks.
        against: dataset folders of the training images, for novelty (empty: no novelty).
        scale: (width, height) the frames are resized to for inference; None: the size the
            checkpoint was validated at, as ``fewshot select`` (as stored if it records none).
        batch: frames per forward pass.
        device: ``auto`` or a torch device name.
        workers: image-reading threads.
    """

    budget: int
    camera: str | None = None
    interventions: Path | None = None
    min_gap_s: float = 2.0
    against: tuple[Path, ...] = ()
    scale: tuple[int, int] | None = None
    batch: int = 4
    device: str = "auto"
    workers: int = 2


@dataclass
class FrameSignals:
    """The per-frame results of the inference pass.

    Attributes:
        table: one row per frame: frame, stamp_ns, and the prediction signals.
        embeddings: (F, D) float32 image embeddings.
        gradients: (F, G) float32 gradient embeddings (BADGE).
        layout: (F, L) float32 layout embeddings (:func:`signals.layout_embedding`).
    """

    table: pd.DataFrame
    embeddings: np.ndarray
    gradients: np.ndarray
    layout: np.ndarray


def _read_prepared(predictor: Predictor, path: Path) -> torch.Tensor:
    from fewshot_seg.formats.images import read_rgb

    return predictor.prepare(read_rgb(path))


#: Frames decoded per chunk. Decoding a chunk at once (in parallel threads) and then running
#: its forward passes measured 3% over the bare forward on the tiny model, against 13-21%
#: when each batch's decoding was interleaved with (or overlapped) the forward passes: on a
#: CPU the model's threads have every core, and decoding between them costs them more than
#: the decoding itself.
READ_CHUNK = 32


def _batches(
    predictor: Predictor, paths: list[Path], batch: int, workers: int, chunk: int = READ_CHUNK
) -> Iterator[tuple[list[int], torch.Tensor]]:
    """Batches of same-sized prepared frames, in order.

    Frames are decoded ``chunk`` at a time in ``workers`` threads (memory stays at one
    chunk).

    Yields:
        ``(indices, images)``: the frames' positions in ``paths`` and their (B, 3, H, W)
        uint8 images.
    """
    import concurrent.futures
    import functools

    def batches_of(
        indices: list[int], images: list[torch.Tensor]
    ) -> Iterator[tuple[list[int], torch.Tensor]]:
        # Consecutive frames of one size form a batch (a log camera's frames all do).
        group: list[int] = []  # positions in this chunk
        for j, image in enumerate(images):
            if group and (image.shape != images[group[0]].shape or len(group) == batch):
                yield [indices[k] for k in group], torch.stack([images[k] for k in group])
                group = []
            group.append(j)
        if group:
            yield [indices[k] for k in group], torch.stack([images[k] for k in group])

    read = functools.partial(_read_prepared, predictor)

    with concurrent.futures.ThreadPoolExecutor(max(1, workers)) as pool:
        for start in range(0, len(paths), chunk):
            indices = list(range(start, min(start + chunk, len(paths))))
            if workers > 0:
                images = list(pool.map(read, [paths[i] for i in indices]))
            else:
                images = [read(paths[i]) for i in indices]
            yield from batches_of(indices, images)


def frame_signals(
    predictor: Predictor,
    source: FrameSource,
    *,
    config: SelectConfig,
    minority: list[int],
    batch: int,
    workers: int,
    progress: Callable[[int, int], None] | None = None,
) -> FrameSignals:
    """One forward pass per frame: the prediction signals and both embeddings."""
    count = len(source)
    columns = {name: np.full(count, np.nan, np.float32) for name in SIGNALS}
    embeddings: np.ndarray | None = None
    gradients: np.ndarray | None = None
    layout: np.ndarray | None = None
    done = 0
    for indices, images in _batches(predictor, source.paths, batch, workers):
        logits, embedding, gradient = predictor.selection_outputs(images)
        softmax = strided_softmax(logits)
        values = prediction_signals(softmax, config.threshold, minority)
        by_class = entropy_by_class(softmax)
        cells = layout_embedding(logits)
        if embeddings is None or gradients is None or layout is None:
            embeddings = np.zeros((count, embedding.shape[1]), np.float32)
            gradients = np.zeros((count, gradient.shape[1]), np.float32)
            layout = np.zeros((count, cells.shape[1]), np.float32)
            class_entropy = np.zeros((count, logits.shape[1]), np.float32)
            class_share = np.zeros((count, logits.shape[1]), np.float32)
        class_entropy[indices] = by_class[0].cpu().numpy()
        class_share[indices] = by_class[1].cpu().numpy()
        embeddings[indices] = embedding.cpu().numpy()
        gradients[indices] = gradient.cpu().numpy()
        layout[indices] = cells.cpu().numpy()
        for name, value in values.items():
            columns[name][indices] = value.cpu().numpy()
        done += len(indices)
        if progress is not None:
            progress(done, count)
    assert embeddings is not None and gradients is not None and layout is not None
    table = pd.DataFrame({"frame": source.names})
    table["stamp_ns"] = (
        pd.array(source.stamps, dtype="Int64") if source.stamps is not None else pd.NA
    )
    for name in SIGNALS:
        table[name] = columns[name]
    # Not a weighted signal: its class weights come from the whole drive, and it is the
    # `balanced` method's measure (batch.choose_batch), not a term of the score.
    table["balanced_entropy"] = balanced_entropy(class_entropy, class_share)
    return FrameSignals(table, embeddings, gradients, layout)


def training_embeddings(
    predictor: Predictor, dataset: str | os.PathLike[str], *, workers: int, batch: int
) -> np.ndarray:
    """(N, D) embeddings of a dataset's training images, from the encoder alone.

    Every sample is used when the dataset has no ``train`` split.
    """
    from fewshot_seg.formats.dataset import read_dataset

    data = read_dataset(dataset)
    samples = data.samples("train") or data.samples()
    if not samples:
        raise FewshotError(dataset, "the dataset has no samples to compare frames with")
    paths = [sample.image for sample in samples]
    out: list[np.ndarray] = []
    order: list[int] = []
    for indices, images in _batches(predictor, paths, batch, workers):
        out.append(predictor.embeddings(images).cpu().numpy())
        order += indices
    embeddings = np.concatenate(out)
    return embeddings[np.argsort(order)]


def _check_options(options: SelectOptions) -> None:
    if options.budget < 1:
        raise FewshotError("--budget", f"must be >= 1, got {options.budget}")
    if not options.min_gap_s >= 0:
        raise FewshotError("--min-gap", f"must be >= 0 seconds, got {options.min_gap_s}")
    if options.batch < 1:
        raise FewshotError("--batch", f"must be >= 1, got {options.batch}")


def _minority_indices(classes: tuple[str, ...], ontology: Ontology, where: str) -> list[int]:
    known = list(ontology.classes)
    unknown = [c for c in classes if c not in known]
    if unknown:
        raise FewshotError(
            where, f"rarity_classes {', '.join(unknown)} not in the model's ontology ({known})"
        )
    return [known.index(c) for c in classes]


@dataclass
class MeasuredFrames:
    """Everything the ranking needs about a drive, from one forward pass per frame.

    Attributes:
        source: the frames.
        table: one row per frame: frame, stamp_ns and a column per signal (NaN: unmeasured).
        embeddings: (F, D) float32 image embeddings.
        gradients: (F, G) float32 gradient embeddings (BADGE).
        layout: (F, L) float32 layout embeddings (what the model sees where).
        reverses: (R,) int64 ns where the vehicle starts backing up.
        interventions: (I,) int64 ns of the interventions (None: no stamps to match).
        predictor: the model's predictor (for the pre-annotations).
        ontology: the model's ontology.
        scale: (width, height) the frames were resized to (None: as stored).
    """

    source: FrameSource
    table: pd.DataFrame
    embeddings: np.ndarray
    gradients: np.ndarray
    layout: np.ndarray
    reverses: np.ndarray
    interventions: np.ndarray | None
    predictor: Predictor
    ontology: Ontology
    scale: tuple[int, int] | None = None


def measure_frames(
    source_path: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    *,
    options: SelectOptions,
    config: SelectConfig,
    progress: ProgressCallback | None = None,
) -> MeasuredFrames:
    """The signals and embeddings of every frame (at ``options.scale``, see :class:`SelectOptions`).

    The budget, ``min_gap_s`` and the config's weights, diversity and duplicates only rank.

    Raises:
        FewshotError: bad source, checkpoint, interventions CSV or dataset.
    """
    from fewshot_seg.evaluate.inference import InferenceOptions, Predictor, choose_scale
    from fewshot_seg.formats.logs.events import read_events
    from fewshot_seg.model import load_model

    source = read_source(source_path, options.camera)
    interventions = source.interventions
    if options.interventions is not None:
        given = read_events(options.interventions)
        interventions = given if interventions is None else np.union1d(interventions, given)
        if source.stamps is None:
            raise FewshotError(
                options.interventions, "the frames have no stamps to match interventions with"
            )
    model = load_model(checkpoint)
    ontology = getattr(model, "ontology", None)
    if ontology is None:
        raise FewshotError(checkpoint, "the checkpoint names no ontology (needed for labels)")
    minority = _minority_indices(config.rarity_classes, ontology, "rarity_classes")
    scale = choose_scale(checkpoint, options.scale).scale
    inference = InferenceOptions(scale=scale, batch=options.batch, device=options.device)
    predictor = Predictor(model, inference)
    report = None if progress is None else (lambda done, total: progress("frames", done, total))
    result = frame_signals(
        predictor,
        source,
        config=config,
        minority=minority,
        batch=options.batch,
        workers=options.workers,
        progress=report,
    )
    table = result.table
    reverses = np.zeros(0, np.int64)
    if source.poses is not None and source.stamps is not None:
        reverses = reverse_events(
            source.poses, config.reverse.speed_mps, config.reverse.min_duration_s
        )
        table["reverse"] = window_before(source.stamps, reverses, config.windows.reverse_s)
    if interventions is not None and source.stamps is not None:
        table["intervention"] = window_before(
            source.stamps, interventions, config.windows.intervention_s
        )
    if options.against:
        reference = np.concatenate(
            [
                training_embeddings(
                    predictor, dataset, workers=options.workers, batch=options.batch
                )
                for dataset in options.against
            ]
        )
        table["novelty"] = novelty(result.embeddings, reference)
    return MeasuredFrames(
        source,
        table,
        result.embeddings,
        result.gradients,
        result.layout,
        reverses,
        interventions,
        predictor,
        ontology,
        scale,
    )


def rank_frames(
    measured: MeasuredFrames, *, config: SelectConfig, budget: int, min_gap_s: float
) -> tuple[pd.DataFrame, pd.DataFrame, list[int]]:
    """Score and pick (:func:`fewshot_seg.select.batch.choose_batch`).

    Returns:
        (selection: one row per pick in pick order, with rank, score, reason and why;
        table: every frame with score, reason and picked; the picks' frame indices).
    """
    from fewshot_seg.select.batch import BatchInputs, Event, choose_batch

    table = measured.table.copy()
    score, reasons = combined_score(table, config.weights)
    table["score"] = score
    table["reason"] = reasons
    events = [Event("reverse", int(s)) for s in measured.reverses]
    if measured.interventions is not None:
        events += [Event("intervention", int(s)) for s in measured.interventions]
    space = {"tokens": measured.embeddings, "layout": measured.layout}[config.embedding]
    inputs = BatchInputs(
        score,
        space,
        measured.gradients,
        measured.source.stamps,
        tuple(events),
        balanced=table["balanced_entropy"].to_numpy(np.float64),
    )
    picks, why_picked = choose_batch(inputs, config=config, budget=budget, min_gap_s=min_gap_s)
    selection = table.iloc[picks].copy()
    selection.insert(0, "rank", np.arange(1, len(picks) + 1))
    # The score method's picks are named by their leading signal, and one whose every
    # signal is 0 was made by the diversity term alone, and says so.
    selection["reason"] = [
        given or leading or "diversity"
        for given, leading in zip(why_picked, selection["reason"], strict=True)
    ]
    selection["why"] = [why(row["reason"], row, config) for _, row in selection.iterrows()]
    table["picked"] = False
    table.loc[table.index[picks], "picked"] = True
    return selection, table, picks


def select_frames(
    source_path: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    options: SelectOptions,
    config: SelectConfig | None = None,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
    measured: MeasuredFrames | None = None,
) -> pd.DataFrame:
    """Rank the frames of ``source_path`` and write the selection folder ``out``.

    Args:
        source_path: a log folder or a folder of images.
        checkpoint: anything :func:`fewshot_seg.model.load_model` reads (with an ontology).
        out: the output folder (see the module docstring).
        options: budget, camera, interventions, gap, novelty reference, inference options.
        config: scoring weights and rules (default: ``configs/select/default.yaml``).
        overwrite: replace an existing ``out``.
        progress: called as ``progress(stage, done, total)``.
        measured: :func:`measure_frames` of the same source, checkpoint, options (budget and
            gap aside) and config: several budgets from one pass per frame (None: measured).

    Returns:
        the selection table (one row per pick, in pick order).

    Raises:
        FewshotError: bad options, source, checkpoint, interventions CSV or dataset.
    """
    from fewshot_seg.select.ranking import load_select_config

    config = config or load_select_config("default")
    _check_options(options)
    out = Path(out)
    refuse_output_inside_inputs(
        out, [source_path, checkpoint, options.interventions, *options.against]
    )
    check_destination(out, overwrite=overwrite)
    if measured is None:
        measured = measure_frames(
            source_path, checkpoint, options=options, config=config, progress=progress
        )
    selection, table, picks = rank_frames(
        measured, config=config, budget=options.budget, min_gap_s=options.min_gap_s
    )
    source, predictor = measured.source, measured.predictor

    def stage(name: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(name, done, total))

    from fewshot_seg.select.outputs import write_selection

    with atomic_directory(out, overwrite=overwrite) as root:
        write_selection(
            root,
            predictor,
            source,
            picks=picks,
            selection=selection,
            table=table,
            ontology=measured.ontology,
            config=config,
            progress=stage("annotate"),
            truth=camera_truth(source, measured.ontology),
        )
        meta = _select_yaml(source_path, checkpoint, options, config, measured, len(picks))
        write_select_yaml(root, meta)
    return selection


def _select_yaml(
    source_path: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    options: SelectOptions,
    config: SelectConfig,
    measured: MeasuredFrames,
    picked: int,
) -> dict:
    """The selection folder's ``select.yaml``: what was selected from, how, and the events."""
    interventions = measured.interventions
    return {
        "source": str(Path(source_path)),
        "kind": measured.source.kind,
        "camera": measured.source.camera,
        "checkpoint": str(Path(checkpoint)),
        "budget": options.budget,
        "picked": picked,
        "frames": len(measured.source),
        "min_gap_s": options.min_gap_s,
        "against": [str(dataset) for dataset in options.against],
        "scale": None if measured.scale is None else list(measured.scale),
        "reverses_ns": [int(s) for s in measured.reverses],
        "interventions_ns": [] if interventions is None else [int(s) for s in interventions],
        "config": config.to_dict(),
    }
