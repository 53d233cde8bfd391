"""Photometric distortion against mmsegmentation 1.2.2's own ``PhotoMetricDistortion``.

The reference is ``tests/fixtures/mmseg_photometric/photometric.npz``, made by its
``make_fixture.py`` with mmseg's transform (the draws recorded as mmseg made them); the
tests need only the fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fewshot_seg.train.config import AugmentConfig, PhotometricConfig
from fewshot_seg.train.data import augment
from fewshot_seg.train.photometric import (
    PhotometricDraw,
    draw_photometric,
    photometric_distortion,
)

FIXTURE = Path(__file__).parent / "fixtures" / "mmseg_photometric" / "photometric.npz"


def _draw(row: np.ndarray) -> PhotometricDraw:
    """A fixture row (brightness, contrast, contrast_first, saturation, hue; NaN = off)."""
    brightness, contrast, first, saturation, hue = (None if np.isnan(v) else v for v in row)
    return PhotometricDraw(
        brightness=brightness,
        contrast=contrast,
        contrast_first=bool(first),
        saturation=saturation,
        hue=None if hue is None else int(hue),
    )


@pytest.fixture(scope="module")
def mmseg_cases() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {key: data[key] for key in data.files}


def test_the_fixture_covers_every_operation_on_and_off_and_both_contrast_orders(mmseg_cases):
    draws = mmseg_cases["draws"]
    applied = ~np.isnan(draws[:, [0, 1, 3, 4]])
    assert applied.any(0).all() and (~applied).any(0).all()
    assert set(draws[:, 2]) == {0.0, 1.0}
    contrast = ~np.isnan(draws[:, 1])
    assert set(draws[contrast, 2]) == {0.0, 1.0}  # contrast applied in both orders
    assert str(mmseg_cases["mmseg_version"]) == "1.2.2"


def test_the_distortion_equals_mmsegs_pixel_for_pixel(mmseg_cases):
    for image, expected, row in zip(
        mmseg_cases["images"], mmseg_cases["outputs"], mmseg_cases["draws"], strict=True
    ):
        before = image.copy()
        out = photometric_distortion(image, _draw(row))
        assert out.dtype == np.uint8 and out.shape == image.shape
        np.testing.assert_array_equal(out, expected)
        np.testing.assert_array_equal(image, before)  # the input is not modified


def test_a_wrong_order_or_a_rounded_value_would_not_match_mmseg(mmseg_cases):
    """Negative controls: the comparison above tells the contrast order and the arithmetic."""
    draws = mmseg_cases["draws"]
    both = np.flatnonzero(~np.isnan(draws[:, 1]) & ~np.isnan(draws[:, 3]))
    mismatches = 0
    for case in both:
        row = draws[case].copy()
        row[2] = 1.0 - row[2]  # the other contrast order
        out = photometric_distortion(mmseg_cases["images"][case], _draw(row))
        mismatches += not np.array_equal(out, mmseg_cases["outputs"][case])
    assert mismatches == len(both) > 0
    bright = np.flatnonzero(~np.isnan(draws[:, 0]))
    rounded = 0
    for case in bright:
        row = draws[case].copy()
        row[0] = np.round(row[0])  # mmseg adds the float shift, then truncates
        out = photometric_distortion(mmseg_cases["images"][case], _draw(row))
        rounded += not np.array_equal(out, mmseg_cases["outputs"][case])
    assert rounded > len(bright) // 2


def test_each_operation_is_drawn_half_the_time_within_its_range():
    config = PhotometricConfig(
        brightness_delta=20, contrast_range=(0.8, 1.2), saturation_range=(0.6, 1.1), hue_delta=5
    )
    rng = np.random.default_rng(0)
    draws = [draw_photometric(config, rng) for _ in range(4000)]
    for name, low, high in (
        ("brightness", -20, 20),
        ("contrast", 0.8, 1.2),
        ("saturation", 0.6, 1.1),
        ("hue", -5, 4),  # numpy's randint(-5, 5), as mmseg draws it: 5 is never drawn
    ):
        values = np.array([getattr(d, name) for d in draws if getattr(d, name) is not None])
        assert 0.46 < len(values) / len(draws) < 0.54, name
        assert low <= values.min() and values.max() <= high, name
    hues = {d.hue for d in draws if d.hue is not None}
    assert hues == set(range(-5, 5))
    assert 0.46 < np.mean([d.contrast_first for d in draws]) < 0.54


def test_zero_deltas_turn_an_operation_off_instead_of_failing():
    config = PhotometricConfig(brightness_delta=0, hue_delta=0)
    rng = np.random.default_rng(0)
    draws = [draw_photometric(config, rng) for _ in range(200)]
    assert {d.hue for d in draws} == {None} and {d.brightness for d in draws} == {None, 0.0}
    image = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    shifted = photometric_distortion(image, PhotometricDraw(0.0, None, False, None, None))
    np.testing.assert_array_equal(shifted, image)


def _config(photometric: PhotometricConfig | None) -> AugmentConfig:
    return AugmentConfig(
        scale=(40, 30),
        ratio_range=(0.75, 1.5),
        crop=(32, 32),
        crop_prob=1.0,
        flip_prob=0.5,
        photometric=photometric,
    )


def test_augment_distorts_the_image_but_keeps_every_crop_and_flip():
    rng = np.random.default_rng(1)
    image = rng.integers(30, 220, (30, 40, 3), dtype=np.uint8)
    label = rng.integers(0, 6, (30, 40), dtype=np.uint8)
    changed = 0
    for key in range(40):
        off_image, off_label = augment(
            image, label, config=_config(None), rng=np.random.default_rng(key)
        )
        on_image, on_label = augment(
            image, label, config=_config(PhotometricConfig()), rng=np.random.default_rng(key)
        )
        np.testing.assert_array_equal(on_label, off_label)  # the same crop and flip
        changed += not np.array_equal(on_image, off_image)
    # Each of the four operations is skipped with probability 1/2: 1/16 of images unchanged.
    assert 28 <= changed < 40


def test_augment_leaves_a_crops_padding_black():
    image = np.full((20, 40, 3), 120, np.uint8)  # shorter than the 32 px crop at ratio <= 1.5
    label = np.zeros((20, 40), np.uint8)
    config = AugmentConfig(
        scale=None,
        crop=(32, 32),
        crop_prob=1.0,
        flip_prob=0.5,
        photometric=PhotometricConfig(brightness_delta=60),
    )
    brightened = 0
    for key in range(30):
        out, out_label = augment(image, label, config=config, rng=np.random.default_rng(key))
        pad = out_label == 255
        assert pad.sum() == 12 * 32
        assert (out[pad] == 0).all()
        brightened += (out[~pad] != 120).any()
    assert brightened > 10
