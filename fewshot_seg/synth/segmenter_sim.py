"""A simulated segmenter: ground truth corrupted the way a real network's output is.

Three corruptions, all growing with range, so that how a map fuses measurements taken at
different ranges matters (the point of the paper's range-based fusion):

1. boundary bleeding: class probabilities are blurred across boundaries with a Gaussian
   whose width (pixels) grows with the depth of the pixel;
2. class confusion: a share ``e(range)`` of each pixel's probability moves to the classes a
   network confuses it with (vegetation <-> obstacle, ground <-> grass, water -> ground);
3. low-frequency logit noise, a smooth random field per class, stronger far away.

Output is float16 (C, H, W) class probabilities in the log's ontology (offroad6), summing
to 1 per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from fewshot_seg.synth.noise import fractal_noise

# Row = true offroad6 class, column = where its confused probability goes
# (ground, grass, vegetation, obstacle, water, sky).
CONFUSION = np.array(
    [
        [0.00, 0.55, 0.10, 0.25, 0.10, 0.00],  # ground
        [0.55, 0.00, 0.40, 0.05, 0.00, 0.00],  # grass
        [0.05, 0.25, 0.00, 0.65, 0.00, 0.05],  # vegetation
        [0.25, 0.05, 0.70, 0.00, 0.00, 0.00],  # obstacle
        [0.60, 0.10, 0.05, 0.05, 0.00, 0.20],  # water
        [0.00, 0.00, 0.30, 0.00, 0.10, 0.60],  # sky (its own share: a sky pixel stays sky)
    ],
    dtype=np.float32,
)


@dataclass(frozen=True)
class SegmenterNoise:
    """Strength of the simulated segmenter's errors.

    Attributes:
        blur_near, blur_far: boundary-bleeding sigma (pixels) at 0 m and at ``far`` m.
        confusion_near, confusion_far: share of probability moved by class confusion.
        logit_noise_near, logit_noise_far: std of the smooth logit noise.
        far: range (m) at which the ``*_far`` values are reached.
        sharpness: temperature of the final softmax (higher: more confident).
    """

    blur_near: float = 0.5
    blur_far: float = 2.5
    confusion_near: float = 0.05
    confusion_far: float = 0.35
    logit_noise_near: float = 0.2
    logit_noise_far: float = 0.6
    far: float = 30.0
    sharpness: float = 1.0


@lru_cache(maxsize=1)
def _ours10_to_offroad6() -> np.ndarray:
    from fewshot_seg.core.ontology import load_remap

    lut = load_remap("ours10").lut[:10]
    return lut.astype(np.uint8)


def ours10_to_offroad6(label: np.ndarray) -> np.ndarray:
    """(H, W) uint8 ours10 classes -> offroad6 classes (by configs/remaps/ours10.yaml)."""
    return _ours10_to_offroad6()[label]


def simulate_semantics(
    label6: np.ndarray,
    distance: np.ndarray,
    *,
    rng: np.random.Generator,
    noise: SegmenterNoise = SegmenterNoise(),
    num_classes: int = 6,
) -> np.ndarray:
    """Simulated segmenter output for one frame.

    Args:
        label6: (H, W) uint8 true offroad6 classes.
        distance: (H, W) float32 range (m) of each pixel's surface; inf for sky.
        rng: the frame's random stream.
        noise: error strengths.
        num_classes: classes of the ontology.

    Returns:
        (C, H, W) float16 probabilities.
    """
    height, width = label6.shape
    rng_m = np.where(np.isfinite(distance), distance, noise.far * 2)
    w = np.clip(rng_m / noise.far, 0, 1).astype(np.float32)
    onehot = (label6[..., None] == np.arange(num_classes)[None, None, :]).astype(np.float32)
    # Bleeding: blur at a few widths and pick per pixel by its range (piecewise linear).
    sigmas = np.linspace(noise.blur_near, noise.blur_far, 3)
    blurred = [_blur(onehot, s) for s in sigmas]
    pos = w * (len(sigmas) - 1)
    lo = np.minimum(pos.astype(np.int64), len(sigmas) - 2)
    frac = (pos - lo)[..., None]
    stack = np.stack(blurred)
    rows, cols = np.mgrid[0:height, 0:width]
    probs = stack[lo, rows, cols] * (1 - frac) + stack[lo + 1, rows, cols] * frac
    # Confusion: move a range-dependent share to the confusable classes.
    e = (noise.confusion_near + (noise.confusion_far - noise.confusion_near) * w)[..., None]
    confusion = CONFUSION[:num_classes, :num_classes]
    probs = (1 - e) * probs + e * (probs @ confusion)
    # Smooth logit noise, one field per class.
    sigma = noise.logit_noise_near + (noise.logit_noise_far - noise.logit_noise_near) * w
    cell = max(4.0, width / 8)
    field = np.stack(
        [fractal_noise(rng, (height, width), cell=cell, octaves=2) for _ in range(num_classes)], -1
    )
    logits = noise.sharpness * np.log(probs + 1e-3) + sigma[..., None] * field
    logits -= logits.max(axis=-1, keepdims=True)
    out = np.exp(logits)
    out /= out.sum(axis=-1, keepdims=True)
    return np.ascontiguousarray(out.transpose(2, 0, 1)).astype(np.float16)


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of an (H, W, C) float32 image, channel groups of at most 4 for OpenCV."""
    parts = [
        cv2.GaussianBlur(np.ascontiguousarray(image[..., i : i + 3]), (0, 0), sigma)
        for i in range(0, image.shape[-1], 3)
    ]
    parts = [p if p.ndim == 3 else p[..., None] for p in parts]
    return np.concatenate(parts, axis=-1)
