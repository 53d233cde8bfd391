"""Photometric distortion of training images: mmsegmentation's ``PhotoMetricDistortion``.

Every Segmenter config of mmsegmentation (and the ADE20K / Cityscapes pipelines they inherit)
ends its training pipeline with it: a random brightness shift, contrast scale, saturation
scale and hue rotation, each applied with probability 1/2, contrast either first or last.
The operations are per pixel with parameters drawn once per image, so applying them before
or after a crop or flip gives the same pixels; :func:`fewshot_seg.train.data.augment`
applies them to the crop, leaving out the padding a crop may add (mmseg pads after).

The arithmetic is mmseg 1.2.2's to the bit (``tests/test_train_photometric.py`` against
``tests/fixtures/mmseg_photometric/``, made with mmseg's own transform): float32
``x * alpha + beta`` clipped to 0..255 and truncated to uint8; saturation and hue on OpenCV's
8-bit HSV (hue 0..179). mmseg works on BGR images and this project on RGB: the HSV of a pixel
does not depend on the channel order it is stored in, so the results are the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fewshot_seg.train.config import PhotometricConfig

#: OpenCV's 8-bit hue range: degrees / 2.
HUE_RANGE = 180


@dataclass(frozen=True)
class PhotometricDraw:
    """The random choices of one image's distortion; None = that operation is not applied.

    Attributes:
        brightness: added to every channel (grey levels, -delta..delta).
        contrast: every channel multiplied by it.
        contrast_first: contrast before saturation and hue (mmseg's ``mode == 1``), else after.
        saturation: the HSV saturation multiplied by it.
        hue: added to the HSV hue (OpenCV units of 2 degrees), modulo 180.
    """

    brightness: float | None
    contrast: float | None
    contrast_first: bool
    saturation: float | None
    hue: int | None


def draw_photometric(config: PhotometricConfig, rng: np.random.Generator) -> PhotometricDraw:
    """One image's choices, as mmseg draws them (each operation with probability 1/2).

    The hue shift is drawn from ``-hue_delta .. hue_delta - 1`` as mmseg's
    ``numpy.random.randint(-hue_delta, hue_delta)`` does (its upper bound is exclusive);
    with ``hue_delta`` 0, where mmseg's draw fails, the hue is left alone.
    """
    brightness = (
        float(rng.uniform(-config.brightness_delta, config.brightness_delta))
        if rng.integers(2)
        else None
    )
    contrast_first = bool(rng.integers(2))
    contrast = float(rng.uniform(*config.contrast_range)) if rng.integers(2) else None
    saturation = float(rng.uniform(*config.saturation_range)) if rng.integers(2) else None
    hue = None
    if rng.integers(2):
        # numpy (and mmseg) refuse randint(0, 0): a hue_delta of 0 leaves the hue alone
        # (no round trip through 8-bit HSV, which is not exact).
        delta = config.hue_delta
        hue = int(rng.integers(-delta, delta)) if delta > 0 else None
    return PhotometricDraw(brightness, contrast, contrast_first, saturation, hue)


def _convert(values: np.ndarray, alpha: float = 1.0, beta: float = 0.0) -> np.ndarray:
    """As mmseg's ``convert``: float32 ``values * alpha + beta``, clipped, truncated to uint8."""
    out = values.astype(np.float32) * np.float32(alpha) + np.float32(beta)
    return np.clip(out, 0, 255).astype(np.uint8)


def photometric_distortion(image: np.ndarray, draw: PhotometricDraw) -> np.ndarray:
    """The distorted image.

    Args:
        image: (H, W, 3) uint8 RGB; not modified.
        draw: the choices (:func:`draw_photometric`).

    Returns:
        (H, W, 3) uint8 RGB, a new array.
    """
    out: np.ndarray = np.array(image, dtype=np.uint8, copy=True)
    if draw.brightness is not None:
        out = _convert(out, beta=draw.brightness)
    if draw.contrast is not None and draw.contrast_first:
        out = _convert(out, alpha=draw.contrast)
    if draw.saturation is not None:
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)
        hsv[:, :, 1] = _convert(hsv[:, :, 1], alpha=draw.saturation)
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if draw.hue is not None:
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)
        hsv[:, :, 0] = (hsv[:, :, 0].astype(np.int64) + draw.hue) % HUE_RANGE
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if draw.contrast is not None and not draw.contrast_first:
        out = _convert(out, alpha=draw.contrast)
    return out
