"""Small generated dataset folders for the training and model tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb

PALETTE = load_ontology("offroad6").colors  # (6, 3): the class colours make classes learnable


def make_color_dataset(
    root: Path,
    n: int = 24,
    size: int = 32,
    seed: int = 0,
    sparsity: float = 0.0,
    splits: tuple[str, ...] = ("train",),
    classes: int = 6,
) -> Path:
    """A dataset folder of ``n`` images in which each class has its own colour (plus noise).

    Each image is a few axis-aligned bands of random classes; ``sparsity`` is the share of
    label pixels set to 255. ``splits`` are cycled over the samples.
    """
    rng = np.random.default_rng(seed)
    with DatasetWriter(root, DatasetInfo(name=root.name, ontology="offroad6", biome="toy")) as w:
        for i in range(n):
            label = np.zeros((size, size), dtype=np.uint8)
            cuts = np.sort(rng.choice(np.arange(4, size - 4), size=2, replace=False))
            bands = rng.choice(classes, size=3, replace=False)
            for band, (lo, hi) in zip(
                bands, zip([0, *cuts], [*cuts, size], strict=True), strict=True
            ):
                if rng.random() < 0.5:
                    label[lo:hi, :] = band
                else:
                    label[:, lo:hi] = band
            image = PALETTE[label].astype(np.int16) + rng.integers(-20, 21, (size, size, 3))
            image = np.clip(image, 0, 255).astype(np.uint8)
            if sparsity:
                label[rng.random((size, size)) < sparsity] = IGNORE_INDEX
            sid = f"s{i:03d}"
            rel = w.image_relpath(sid, ".png")
            write_rgb(w.root / rel, image)
            w.add(id=sid, image=rel, label=w.write_label(sid, label), split=splits[i % len(splits)])
    return root


# --------------------------------------------------------------------------- augmentation
