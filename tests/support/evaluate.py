"""Builders shared by the evaluation / prediction / export / experiment tests (no tests here).

A generated dataset whose class regions are flat colours (plus noise), and a tiny Segmenter
checkpoint made with the model package's own ``build_model`` + ``save_checkpoint``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb


def make_dataset(
    root: Path,
    count: int = 4,
    size: tuple[int, int] = (40, 56),
    split: str = "test",
    seed: int = 0,
    ignore_share: float = 0.2,
) -> Path:
    """A dataset folder in offroad6: horizontal bands of classes, some pixels 255.

    Args:
        root: the dataset folder to write (must not exist).
        count: number of samples.
        size: (height, width) of every image.
        split: the manifest split of every sample.
        seed: seed of the random class bands and ignored pixels.
        ignore_share: share of pixels set to 255 (unlabelled).
    """
    ontology = load_ontology("offroad6")
    rng = np.random.default_rng(seed)
    height, width = size
    with DatasetWriter(root, DatasetInfo("generated", "offroad6", biome="toy")) as writer:
        for i in range(count):
            bands = rng.permutation(ontology.num_classes)[:3]
            rows = np.sort(rng.integers(1, height - 1, size=2))
            label = np.full((height, width), bands[0], dtype=np.uint8)
            label[rows[0] :] = bands[1]
            label[rows[1] :] = bands[2]
            rgb = ontology.colors[label].astype(np.int16)
            rgb = np.clip(rgb + rng.integers(-20, 21, rgb.shape), 0, 255).astype(np.uint8)
            label[rng.random((height, width)) < ignore_share] = IGNORE_INDEX
            sample_id = f"img{i:02d}"
            image_rel = writer.image_relpath(sample_id, ".png")
            write_rgb(writer.root / image_rel, rgb)
            writer.add(
                id=sample_id,
                image=image_rel,
                label=writer.write_label(sample_id, label),
                split=split,
            )
    return root


def tiny_model(n_cls: int = 6, seed: int = 0):
    """The tiny Segmenter of configs/models/segmenter_tiny.yaml, seeded random weights."""
    import torch

    from fewshot_seg.model import build_model

    config = read_yaml_mapping(resolve_config("models", "segmenter_tiny"))
    config.pop("pretrained", None)
    config["n_cls"] = n_cls
    torch.manual_seed(seed)
    return build_model(config).eval()


def make_checkpoint(path: Path, seed: int = 0, scale=None) -> Path:
    """A tiny offroad6 checkpoint written by the model package's ``save_checkpoint``.

    ``scale``: the :class:`~fewshot_seg.model.CheckpointScale` to record (None: none, as a
    checkpoint written before issue 31).
    """
    from fewshot_seg.model import save_checkpoint

    ontology = load_ontology("offroad6")
    model = tiny_model(ontology.num_classes, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_checkpoint(model, path, ontology=ontology, scale=scale)


def softmax(logits: np.ndarray, axis: int = 0) -> np.ndarray:
    shifted = np.exp(logits - logits.max(axis=axis, keepdims=True))
    return shifted / shifted.sum(axis=axis, keepdims=True)
