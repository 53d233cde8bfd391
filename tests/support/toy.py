"""A small generated source dataset in the YCOR release layout.

Used by the foundation demo, the remap benchmark (when the real YCOR is absent) and tests:
each sample is a scene with sky on top, a vegetation band, trail and grass below, and a few
obstacle and puddle blobs, stored exactly as YCOR stores it (``rgb.jpg`` + palette
``labels.png`` whose pixel values are the palette indices of configs/ontologies/yamaha.yaml).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from fewshot_seg.core.classes import label_values
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.images import write_rgb

# YCOR palette indices used below, from configs/ontologies/yamaha.yaml.
_VOID, _SMOOTH, _GRASS, _ROUGH, _PUDDLE, _OBSTACLE, _LOWVEG, _HIGHVEG, _SKY = label_values(
    "yamaha",
    (
        "void",
        "smooth_trail",
        "traversable_grass",
        "rough_trail",
        "puddle",
        "obstacle",
        "non_traversable_low_vegetation",
        "high_vegetation",
        "sky",
    ),
)


def toy_yamaha_label(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """One generated YCOR-style label map.

    Returns:
        (height, width) uint8 YCOR palette indices (0..8).
    """
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    horizon = int(height * rng.uniform(0.25, 0.45))
    treeline = (
        horizon
        + int(height * rng.uniform(0.05, 0.2))
        + ((height * 0.04) * np.sin(cols / width * rng.uniform(3, 9) + rng.uniform(0, 6))).astype(
            int
        )
    )
    label = np.full((height, width), _GRASS, dtype=np.uint8)
    label[rows < treeline] = _HIGHVEG
    label[np.broadcast_to(rows < horizon, label.shape)] = _SKY
    # A trail that widens towards the camera.
    centre = width * rng.uniform(0.35, 0.65)
    half = (rows - treeline) / np.maximum(1, height - treeline) * width * 0.25
    trail = (np.abs(cols - centre) < half) & (rows >= treeline)
    label[trail] = rng.choice([_SMOOTH, _ROUGH])
    label[(rows >= treeline) & (np.abs(cols - centre) < half * 1.4) & ~trail] = _LOWVEG
    for kind in (_OBSTACLE, _OBSTACLE, _PUDDLE):
        cy = rng.uniform(min(treeline.mean() + 5, height - 6), height - 5)
        cx = rng.uniform(0, width)
        ry = rng.uniform(2, max(3.0, height * 0.06))
        rx = rng.uniform(2, max(4.0, width * 0.06))
        label[((rows - cy) / ry) ** 2 + ((cols - cx) / rx) ** 2 < 1] = kind
    label[height - max(1, height // 16) :] = _VOID  # the hood
    return label


def toy_image(label: np.ndarray, colours: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An RGB picture of a label: the class colours darkened, with texture noise.

    Args:
        label: (H, W) uint8 class values indexing ``colours``.
        colours: (K, 3) uint8 RGB per value.
        rng: the texture noise's random generator.

    Returns:
        (H, W, 3) uint8.
    """
    base = colours[label].astype(np.float32) * 0.7
    noise = rng.normal(0.0, 12.0, size=label.shape + (1,)).astype(np.float32)
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def write_toy_yamaha(
    root: str | os.PathLike[str],
    train: int = 8,
    valid: int = 4,
    size: tuple[int, int] = (128, 96),
    seed: int = 0,
) -> Path:
    """Write a generated source in the YCOR layout: ``{train,valid}/iidNNNNNN/...``.

    Args:
        root: the folder to create (it becomes the ``yamaha_v0`` equivalent).
        train: samples in the ``train`` split folder.
        valid: samples in the ``valid`` split folder.
        size: (width, height) of every image.
        seed: everything is a function of it.

    Returns:
        ``root``.
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    ontology = load_ontology("yamaha")
    palette = np.zeros((256, 3), dtype=np.uint8)
    palette[ontology.ids] = ontology.colors
    flat_palette = palette.reshape(-1).tolist()
    number = 0
    for split, count in (("train", train), ("valid", valid)):
        for _ in range(count):
            folder = root / split / f"iid{number:06d}"
            folder.mkdir(parents=True, exist_ok=True)
            label = toy_yamaha_label(rng, *size)
            im = Image.fromarray(label, mode="P")
            im.putpalette(flat_palette)
            im.save(folder / "labels.png")
            write_rgb(folder / "rgb.jpg", toy_image(label, palette, rng))
            number += 1
    return root
