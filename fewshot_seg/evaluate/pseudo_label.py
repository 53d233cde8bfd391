"""`fewshot pseudo-label`: a model's confident predictions as the labels of a new dataset.

Self-training (pseudo-labels: Lee, ICML 2013 workshop; for segmentation, Zou et al., ECCV
2018): the few-shot model segments the frames nobody labelled (the rest of the survey of
the day), and the pixels it is sure of, at or above ``threshold``, become labels; every
other pixel is unlabelled (255, ignored by training and by the metrics), as a sparse label
is. The output is an ordinary dataset folder (``docs/formats.md``), so it joins a
composition as one more dataset beside the hand-labelled shots.

Measured (docs/training.md, "Self-training"): the 25 picked shots of the demo's seeds 0-2
plus the survey's other 163 frames pseudo-labelled at 0.9 raised the held-out obstacle IoU
from 27.7 / 33.1 / 25.1 to 31.5 / 34.5 / 28.6, but seed 2's popup map then never marked
the rock: the confident errors it learns from are rocks called vegetation.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fewshot_seg.core.atomic import check_destination, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.metric import UNASSIGNED_VALUE, check_threshold
from fewshot_seg.evaluate.inference import InferenceOptions, Predictor
from fewshot_seg.evaluate.predict import class_map

#: The default confidence of a pseudo-label: well above the paper's 0.5 rule, so that the
#: model's doubtful pixels (most of its false obstacles in the demo) teach nothing.
PSEUDO_LABEL_THRESHOLD = 0.9

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class PseudoLabelOptions:
    """How ``fewshot pseudo-label`` labels a dataset's images.

    Attributes:
        threshold: a pixel gets the model's class where that class's probability is at least
            this (0..1), else it is unlabelled (255).
        exclude: sample ids left out (e.g. the frames labelled by hand).
        inference: how the model is run (batch, mode, scale, device, half).
        overwrite: replace an existing output folder.
        workers: image reader threads.
    """

    threshold: float = PSEUDO_LABEL_THRESHOLD
    exclude: frozenset[str] = frozenset()
    inference: InferenceOptions = field(default_factory=InferenceOptions)
    overwrite: bool = False
    workers: int = 2


@dataclass(frozen=True)
class PseudoLabels:
    """What :func:`pseudo_label_dataset` wrote.

    Attributes:
        images: samples written.
        excluded: samples of the source left out by ``exclude``.
        labelled_fraction: share of the written pixels that got a class (0..1).
        pixels_per_class: pseudo-labelled pixels per class name of the ontology.
    """

    images: int
    excluded: int
    labelled_fraction: float
    pixels_per_class: dict[str, int]


def excluded_ids(datasets: Iterable[str | os.PathLike[str]]) -> frozenset[str]:
    """The sample ids of dataset folders (the frames already labelled by hand)."""
    from fewshot_seg.formats.dataset import read_dataset

    return frozenset(sample.id for folder in datasets for sample in read_dataset(folder).samples())


def pseudo_label_dataset(
    checkpoint: str | os.PathLike[str],
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    options: PseudoLabelOptions | None = None,
    progress: ProgressCallback | None = None,
) -> PseudoLabels:
    """Write ``out``: the images of dataset ``source`` labelled by the checkpoint's model.

    Every sample keeps its id, split and biome; its image is copied and its label is the
    model's class map at ``options.threshold`` (255 below it). The model must label in the
    source's ontology (the classes are the dataset's indices). ``dataset.yaml`` records the
    checkpoint, the threshold and the source under ``pseudo_labels``. Written atomically.

    Args:
        checkpoint: anything :func:`fewshot_seg.model.load_model` reads.
        source: a dataset folder; its own labels, if any, are not read.
        out: the new dataset folder.
        options: threshold, exclusions, inference.
        progress: ``progress(done, total)`` after every image.

    Raises:
        FewshotError: a bad threshold, another ontology, every sample excluded, an existing
            ``out`` without ``overwrite``, ``out`` inside an input.
    """
    from fewshot_seg.formats.dataset import DatasetWriter, read_dataset
    from fewshot_seg.formats.images import read_rgb
    from fewshot_seg.model import load_model

    options = options or PseudoLabelOptions()
    check_threshold(options.threshold)
    options.inference.check()
    refuse_output_inside_inputs(out, [checkpoint, source])
    dataset = read_dataset(source)
    samples = [s for s in dataset.samples() if s.id not in options.exclude]
    excluded = len(dataset) - len(samples)
    if not samples:
        raise FewshotError(source, f"every one of its {len(dataset)} samples is excluded")
    check_destination(out, overwrite=options.overwrite)
    model = load_model(checkpoint)
    ontology = getattr(model, "ontology", None)
    if ontology is None or ontology.name != dataset.ontology.name:
        named = "no ontology" if ontology is None else f"ontology {ontology.name}"
        raise FewshotError(
            checkpoint, f"the model has {named}, the dataset {dataset.ontology.name}"
        )
    # The source's own fields, another name, and this step's provenance as the only extra.
    info = replace(
        dataset.info,
        name=f"{dataset.info.name}_pseudo",
        extra={
            "pseudo_labels": {
                "checkpoint": str(Path(checkpoint).resolve()),
                "threshold": float(options.threshold),
                "source": str(Path(source).resolve()),
                "excluded": excluded,
            }
        },
    )
    predictor = Predictor(model, options.inference)
    counts = np.zeros(len(ontology.classes), dtype=np.int64)
    total = 0
    with DatasetWriter(out, info, overwrite=options.overwrite) as writer:
        stream = predictor.stream(samples, lambda s: read_rgb(s.image), options.workers)
        for done, (sample, probs) in enumerate(stream, start=1):
            label = class_map(probs, options.threshold)
            image = writer.image_relpath(sample.id, sample.image.suffix)
            shutil.copyfile(sample.image, writer.root / image)
            writer.add(
                id=sample.id,
                image=image,
                label=writer.write_label(sample.id, label),
                biome=sample.biome,
                source=sample.source,
                split=sample.split,
            )
            kept = label[label != UNASSIGNED_VALUE]
            counts += np.bincount(kept, minlength=len(counts))[: len(counts)]
            total += label.size
            if progress is not None:
                progress(done, len(samples))
    return PseudoLabels(
        images=len(samples),
        excluded=excluded,
        labelled_fraction=float(counts.sum() / max(total, 1)),
        pixels_per_class={name: int(n) for name, n in zip(ontology.classes, counts, strict=True)},
    )
