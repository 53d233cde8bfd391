"""`fewshot eval`: score a checkpoint, or saved probabilities, on a dataset's split.

With the paper's 0.5 rule (``docs/evaluation.md``, "The 0.5 rule"), streaming over the images.

Each image's (C, C + 1) confusion is computed once; it gives the per-image row and is added
to the test-set total, so only one image's probabilities are in memory at a time.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fewshot_seg.core.atomic import atomic_directory, check_destination, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError, warn
from fewshot_seg.core.metric import CONFIDENCE_THRESHOLD, ConfusionMatrix, check_threshold
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.evaluate.inference import InferenceOptions, Predictor, prefetch
from fewshot_seg.formats.dataset import Dataset, Sample, read_dataset
from fewshot_seg.formats.npy import read_npy

#: ``progress(done, total, status)``: status is the running mIoU ("mIoU 41.2").
ProgressCallback = Callable[[int, int, str], None]


@dataclass(frozen=True)
class EvalOptions:
    """What ``fewshot eval`` does besides the source of predictions.

    Attributes:
        threshold: the confidence rule (0.5; 0 = plain argmax).
        split: manifest split to score (``test``); None or ``all`` scores every sample.
        inference: how a checkpoint is run (ignored for saved predictions).
        samples: number of qualitative pictures written to ``samples/``.
        limit: score only the first ``limit`` samples of the split (None: all of them).
        overwrite: replace an existing output folder.
        workers: reader threads.
    """

    threshold: float = CONFIDENCE_THRESHOLD
    split: str | None = "test"
    inference: InferenceOptions = field(default_factory=InferenceOptions)
    samples: int = 8
    limit: int | None = None
    overwrite: bool = False
    workers: int = 2


@dataclass
class EvalResult:
    """What an evaluation produced (also written to the output folder)."""

    out: Path
    matrix: ConfusionMatrix
    ontology: Ontology
    metrics: dict[str, Any]
    per_image: list[dict[str, Any]]


def select_samples(dataset: Dataset, split: str | None) -> list[Sample]:
    """The labelled samples of ``split`` (all labelled samples for None / ``all``)."""
    chosen = None if split in (None, "", "all") else split
    samples = [s for s in dataset.samples(chosen) if s.label is not None]
    if not samples:
        known = sorted({s for s in dataset.manifest["split"] if s})
        where = f"split {chosen!r}" if chosen else "the dataset"
        raise FewshotError(
            dataset.root / "manifest.csv",
            f"no labelled samples in {where} (splits: {', '.join(known) or 'none'}; "
            "use --split all for every sample)",
        )
    return samples


def check_model_ontology(model: torch.nn.Module, ontology: Ontology, where: Path) -> None:
    """The checkpoint must predict the dataset's classes, in the same order."""
    # ``n_cls``: the Segmenter's own name for its class count (the original release's key).
    num_classes = int(getattr(model, "n_cls", ontology.num_classes))
    if num_classes != ontology.num_classes:
        raise FewshotError(
            where,
            f"model has {num_classes} classes, dataset ontology {ontology.name} has "
            f"{ontology.num_classes}",
        )
    own = getattr(model, "ontology", None)
    if own is not None and tuple(own.classes) != tuple(ontology.classes):
        raise FewshotError(
            where,
            f"model classes ({', '.join(own.classes)}) differ from the dataset's "
            f"({', '.join(ontology.classes)})",
        )


def read_probabilities(path: Path, num_classes: int, size: tuple[int, int]) -> np.ndarray:
    """Saved probabilities of one image, checked.

    Args:
        path: ``<id>.npy`` holding float (C, H, W).
        num_classes: C of the ontology.
        size: (H, W) of the label.

    Returns:
        (C, H, W) float32 (memory-mapped where the file allows).
    """
    if not path.is_file():
        raise FewshotError(path, "no such file (expected one <id>.npy per test sample)")
    probs = read_npy(path, mmap=True)
    if not np.issubdtype(probs.dtype, np.floating):
        raise FewshotError(path, f"probabilities must be float, got {probs.dtype}")
    expected = (num_classes, *size)
    if probs.shape != expected:
        raise FewshotError(
            path, f"shape {tuple(probs.shape)}, expected (C, H, W) = {expected} (label size)"
        )
    return np.array(probs, dtype=np.float32)  # a writable copy of one image, off the mmap


def _stream_saved(
    samples: list[Sample], dataset: Dataset, folder: Path, workers: int
) -> Iterator[tuple[Sample, np.ndarray, torch.Tensor]]:
    if not folder.is_dir():
        raise FewshotError(folder, "no such predictions folder")
    c = dataset.ontology.num_classes

    def load(sample: Sample) -> tuple[Sample, np.ndarray, torch.Tensor]:
        label = dataset.read_label(sample)
        probs = read_probabilities(folder / f"{sample.id}.npy", c, label.shape)
        return sample, label, torch.from_numpy(probs)

    yield from prefetch(load, samples, workers=workers)


def _stream_model(
    samples: list[Sample], dataset: Dataset, checkpoint: Path, options: EvalOptions
) -> Iterator[tuple[Sample, np.ndarray, torch.Tensor]]:
    from fewshot_seg.model import load_model

    model = load_model(checkpoint)
    check_model_ontology(model, dataset.ontology, checkpoint)
    predictor = Predictor(model, options.inference)
    labels: dict[str, np.ndarray] = {}

    def read(sample: Sample) -> np.ndarray:
        rgb, label = dataset.read_pair(sample)
        labels[sample.id] = label
        return rgb

    for sample, probs in predictor.stream(samples, read, options.workers):
        yield sample, labels.pop(sample.id), probs


def evaluate_dataset(
    dataset_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str] | None = None,
    *,
    predictions: str | os.PathLike[str] | None = None,
    options: EvalOptions | None = None,
    progress: ProgressCallback | None = None,
) -> EvalResult:
    """Score a checkpoint or saved probabilities and write the report folder ``out``.

    Args:
        dataset_path: the dataset folder (labels in its ontology).
        out: the report folder: ``metrics.json``, ``per_class.csv``, ``table.md``,
            ``per_image.csv``, ``confusion.png``, ``samples/`` (see :mod:`.report`).
        checkpoint: a model checkpoint (anything :func:`fewshot_seg.model.load_model` reads).
        predictions: or a folder of ``<id>.npy`` float (C, H, W) probabilities.
        options: threshold, split, inference mode, number of qualitative samples.
        progress: ``progress(done, total)`` after every image.

    Raises:
        FewshotError: neither or both sources, bad dataset, missing or misshaped
            predictions, a model of other classes, an existing ``out``.
    """
    from fewshot_seg.evaluate import report

    options = options or EvalOptions()
    check_threshold(options.threshold)
    if options.samples < 0:
        raise FewshotError("--samples", f"must be >= 0, got {options.samples}")
    if options.limit is not None and options.limit < 1:
        raise FewshotError("--limit", f"must be >= 1, got {options.limit}")
    if (checkpoint is None) == (predictions is None):
        raise FewshotError("fewshot eval", "give a CHECKPOINT or --predictions DIR (one of them)")
    options.inference.check()
    dataset = read_dataset(dataset_path)
    samples = select_samples(dataset, options.split)[: options.limit]
    ontology = dataset.ontology
    out = Path(out)
    refuse_output_inside_inputs(out, [dataset_path, checkpoint, predictions])
    check_destination(out, overwrite=options.overwrite)
    if checkpoint is not None:
        stream = _stream_model(samples, dataset, Path(checkpoint), options)
    else:
        assert predictions is not None  # one of the two, checked above
        stream = _stream_saved(samples, dataset, Path(predictions), options.workers)

    c = ontology.num_classes
    total = ConfusionMatrix(c, threshold=options.threshold)
    pictured = set(report.spread_indices(len(samples), options.samples))
    rows: list[dict[str, Any]] = []
    with atomic_directory(out, overwrite=options.overwrite) as tmp:
        for done, (sample, label, probs) in enumerate(stream, start=1):
            target = torch.tensor(label, device=probs.device)  # a copy: PIL arrays are read-only
            image_matrix = ConfusionMatrix(c, options.threshold, device=probs.device)
            image_matrix.update(probs[None], target[None])
            total.merge(image_matrix)
            rows.append(report.per_image_row(sample.id, image_matrix, ontology))
            if done - 1 in pictured:
                from fewshot_seg.core.metric import threshold_predictions
                from fewshot_seg.formats.images import read_rgb

                pred = threshold_predictions(probs[None], options.threshold)[0]
                report.write_sample(
                    tmp / "samples" / f"{sample.id}.png",
                    read_rgb(sample.image),
                    label,
                    pred=pred.cpu().numpy(),
                    ontology=ontology,
                    threshold=options.threshold,
                )
            if progress is not None:
                miou = total.miou()
                progress(done, len(samples), "" if miou != miou else f"mIoU {miou:.1f}")
        scale = options.inference.scale if checkpoint is not None else None
        settings = options.inference.refine if checkpoint is not None else None
        refine = asdict(settings) if settings is not None else None
        metrics = report.report_metrics(total, ontology, scale=scale, refine=refine)
        biomes = {sample.biome for sample in samples}
        counts = report.training_counts(Path(checkpoint), biomes) if checkpoint else None
        report.write_report(
            tmp, total, ontology, per_image=rows, counts=counts, scale=scale, refine=refine
        )
    source = Path(checkpoint) if checkpoint is not None else Path(predictions)  # type: ignore[arg-type]
    for text in report.result_warnings(total, ontology, Path(checkpoint) if checkpoint else None):
        warn(source, text)
    return EvalResult(out=out, matrix=total, ontology=ontology, metrics=metrics, per_image=rows)
