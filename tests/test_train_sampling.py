"""Recipe options for minority classes.

mmseg's crop re-sampling (``augment.cat_max_ratio``), DAFormer's rare-class sampling
(``sampling.mode: rare_class``) and the in-biome share of an epoch
(``sampling.in_biome_share``).
"""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.train.config import load_train_config
from fewshot_seg.train.data import CROP_TRIES, random_crop
from fewshot_seg.train.sampling import (
    InBiomeShareSampler,
    RareClassSampler,
    make_sampler,
    rare_class_probabilities,
)


def _open_ground_with_a_rock() -> tuple[np.ndarray, np.ndarray]:
    """A 100x100 label of class 0 with a 35x35 class-3 rock near a corner (12% of pixels)."""
    label = np.zeros((100, 100), np.uint8)
    label[60:95, 60:95] = 3
    image = np.zeros((100, 100, 3), np.uint8)
    return image, label


def _passes(window: np.ndarray, ratio: float) -> bool:
    """Mmseg's test: more than one class, none above ``ratio`` of the labelled pixels."""
    counts = np.bincount(window[window != 255].ravel())
    counts = counts[counts > 0]
    return len(counts) > 1 and counts.max() < ratio * counts.sum()


def test_cat_max_ratio_redraws_crops_dominated_by_one_class():
    image, label = _open_ground_with_a_rock()
    crops = {
        ratio: [
            random_crop(
                image, label, crop=(32, 32), rng=np.random.default_rng(i), cat_max_ratio=ratio
            )[1]
            for i in range(400)
        ]
        for ratio in (1.0, 0.75)
    }
    passing = {r: np.mean([_passes(w, 0.75) for w in c]) for r, c in crops.items()}
    with_rock = {r: np.mean([(w == 3).any() for w in c]) for r, c in crops.items()}
    # One draw passes about 17% of the time; ten draws, 1 - 0.83^10 ~ 84% of the time.
    assert passing[1.0] < 0.25 and passing[0.75] > 0.7
    assert with_rock[1.0] < 0.5 and with_rock[0.75] > 0.8


def test_cat_max_ratio_off_is_the_plain_crop_bit_for_bit():
    image, label = _open_ground_with_a_rock()
    image = np.random.default_rng(0).integers(0, 255, (100, 100, 3), dtype=np.uint8)
    for seed in range(20):
        a = random_crop(image, label, crop=(40, 30), rng=np.random.default_rng(seed))
        rng = np.random.default_rng(seed)
        top, left = int(rng.integers(0, 71)), int(rng.integers(0, 61))
        np.testing.assert_array_equal(a[0], image[top : top + 30, left : left + 40])
        np.testing.assert_array_equal(a[1], label[top : top + 30, left : left + 40])


def test_cat_max_ratio_gives_up_after_ten_draws():
    image = np.zeros((50, 50, 3), np.uint8)
    label = np.zeros((50, 50), np.uint8)  # one class everywhere: no crop can pass
    rng = np.random.default_rng(3)
    random_crop(image, label, crop=(20, 20), rng=rng, cat_max_ratio=0.5)
    reference = np.random.default_rng(3)
    reference.integers(0, 31, 2 * CROP_TRIES)  # ten (top, left) pairs were drawn
    assert rng.integers(0, 1 << 30) == reference.integers(0, 1 << 30)


def _pixels() -> np.ndarray:
    """(N, C) per-image pixel counts: 90 images of ground + sky, 10 that also hold water."""
    pixels = np.zeros((100, 3), np.int64)
    pixels[:, 0] = 1000
    pixels[:, 2] = 300
    pixels[90:, 1] = 50
    return pixels


def test_rare_class_probabilities_follow_daformer():
    pixels = _pixels()
    freq = pixels.sum(0) / pixels.sum()
    for t in (0.01, 0.1, 1.0):
        expected = np.exp((1 - freq) / t)
        np.testing.assert_allclose(rare_class_probabilities(pixels, t), expected / expected.sum())
    absent = np.c_[pixels, np.zeros(100, np.int64)]
    assert rare_class_probabilities(absent, 0.1)[3] == 0


def test_rare_class_sampler_draws_rare_images_often_and_deterministically():
    pixels = _pixels()
    sampler = RareClassSampler(pixels, temperature=0.1, seed=4)
    sampler.set_epoch(2)
    keys = list(sampler)
    assert len(keys) == 100 and {e for e, _ in keys} == {2}
    indices = np.array([i for _, i in keys])
    # P(water) = softmax((1 - f) / 0.1): ~0.83 of the draws pick water, whose holders are
    # images 90..99; uniform shuffling would give 10%.
    p_water = rare_class_probabilities(pixels, 0.1)[1]
    share = (indices >= 90).mean()
    assert p_water > 0.7 and abs(share - (p_water + (1 - p_water) * 0.1)) < 0.12
    # A pure function of (seed, epoch, dataset): the same keys again, others next epoch.
    again = RareClassSampler(pixels, temperature=0.1, seed=4)
    again.set_epoch(2)
    assert list(again) == keys
    again.set_epoch(3)
    assert list(again) != keys


def test_rare_class_sampler_shards_one_order():
    pixels = _pixels()
    whole = RareClassSampler(pixels, 0.1, seed=1)
    shards = [RareClassSampler(pixels, 0.1, seed=1, rank=r, world_size=3) for r in range(3)]
    order = [i for _, i in whole]
    assert all(len(s) == 34 for s in shards)
    merged = [None] * 102
    for r, s in enumerate(shards):
        merged[r::3] = [i for _, i in s]
    assert merged[:100] == order and merged[100:] == order[:2]


def test_rare_class_sampler_resumed_mid_epoch_skips_what_was_drawn():
    """A run resumed mid-epoch (``set_epoch(epoch, start)``) continues the same draws."""
    pixels = _pixels()
    for rank, world in [(0, 1), (1, 2)]:
        whole = RareClassSampler(pixels, 0.1, seed=3, rank=rank, world_size=world)
        whole.set_epoch(5)
        resumed = RareClassSampler(pixels, 0.1, seed=3, rank=rank, world_size=world)
        resumed.set_epoch(5, start=17)
        assert list(resumed) == list(whole)[17:]


def test_config_fields_default_off_and_check_values(tmp_path):
    paper = load_train_config("paper")
    assert paper.augment.cat_max_ratio == 1.0 and paper.sampling.mode == "uniform"
    on = load_train_config(
        "tiny",
        ["augment.cat_max_ratio=0.75", "sampling.mode=rare_class", "sampling.temperature=0.1"],
    )
    assert on.augment.cat_max_ratio == 0.75
    assert (on.sampling.mode, on.sampling.temperature) == ("rare_class", 0.1)
    demo = load_train_config("demo_cpu")
    assert demo.sampling.mode == "uniform" and demo.augment.cat_max_ratio < 1
    for bad in ("augment.cat_max_ratio=0", "augment.cat_max_ratio=1.5", "sampling.mode=often",
                "sampling.temperature=0"):  # fmt: skip
        with pytest.raises(FewshotError, match=bad.split("=")[0]):
            load_train_config("tiny", [bad])


def test_make_sampler_reads_the_labels(tmp_path):
    from fewshot_seg.formats.images import write_label

    paths = []
    for i in range(6):
        label = np.zeros((8, 8), np.uint8)
        label[:2] = 255
        if i == 5:
            label[4:, 4:] = 1  # the only image with class 1
        paths.append(tmp_path / f"{i}.png")
        write_label(paths[-1], label)
    config = load_train_config("tiny", ["sampling.mode=rare_class", "sampling.temperature=0.05"])
    sampler = make_sampler(config.sampling, paths, num_classes=3, seed=0)
    assert isinstance(sampler, RareClassSampler)
    np.testing.assert_array_equal(sampler.holders[1], [5])
    assert [i for _, i in sampler].count(5) >= 4
    uniform = make_sampler(load_train_config("tiny").sampling, paths, num_classes=3, seed=0)
    assert sorted(i for _, i in uniform) == list(range(6))


def _in_biome_mask(outside: int = 250, inside: int = 20) -> np.ndarray:
    return np.r_[np.zeros(outside, bool), np.ones(inside, bool)]


def test_in_biome_share_draws_the_share_in_whole_passes_over_the_shots():
    mask = _in_biome_mask()
    sampler = InBiomeShareSampler(mask, 0.4, seed=2)
    sampler.set_epoch(3)
    order = np.array([i for _, i in sampler])
    assert len(order) == 270  # the epoch keeps its length
    inside = order[mask[order]]
    assert len(inside) == round(0.4 * 270)
    # 108 draws over 20 shots: five whole passes (each shot 5 times), then 8 of a sixth.
    counts = np.bincount(inside - 250, minlength=20)
    assert sorted(set(counts)) == [5, 6] and (counts == 6).sum() == 8
    outside = order[~mask[order]]
    assert len(set(outside)) == len(outside) == 270 - 108  # no out-of-biome repeats
    # Shuffled together, not all shots first.
    assert 0.2 < np.flatnonzero(mask[order]).mean() / 270 < 0.8
    again = InBiomeShareSampler(mask, 0.4, seed=2)
    again.set_epoch(3)
    assert [i for _, i in again] == order.tolist()
    again.set_epoch(4)
    assert [i for _, i in again] != order.tolist()


def test_in_biome_share_resumes_and_shards_like_every_sampler():
    mask = _in_biome_mask(30, 7)
    whole = InBiomeShareSampler(mask, 0.5, seed=1)
    whole.set_epoch(2)
    resumed = InBiomeShareSampler(mask, 0.5, seed=1)
    resumed.set_epoch(2, start=11)
    assert list(resumed) == list(whole)[11:]
    shards = [InBiomeShareSampler(mask, 0.5, seed=1, rank=r, world_size=2) for r in range(2)]
    for shard in shards:
        shard.set_epoch(2)
    merged = [i for pair in zip(*(list(s) for s in shards), strict=False) for _, i in pair]
    assert merged[:37] == [i for _, i in whole]


def test_make_sampler_in_biome_share(tmp_path):
    paths = [tmp_path / f"{i}.png" for i in range(10)]
    mask = [False] * 8 + [True] * 2
    config = load_train_config("tiny", ["sampling.in_biome_share=0.5"])
    sampler = make_sampler(config.sampling, paths, num_classes=3, seed=0, in_biome=mask)
    assert isinstance(sampler, InBiomeShareSampler)
    assert sum(i >= 8 for _, i in sampler) == 5
    # A zero-shot run of the same recipe has no shots: every sample once.
    plain = make_sampler(config.sampling, paths, num_classes=3, seed=0, in_biome=[False] * 10)
    assert not isinstance(plain, InBiomeShareSampler)
    assert sorted(i for _, i in plain) == list(range(10))
    both = load_train_config(
        "tiny", ["sampling.in_biome_share=0.5", "sampling.mode=rare_class"]
    ).sampling
    with pytest.raises(FewshotError, match="in_biome_share"):
        make_sampler(both, paths, num_classes=3, seed=0, in_biome=mask)
    for bad in ("0", "1", "1.5"):
        with pytest.raises(FewshotError, match="in_biome_share"):
            load_train_config("tiny", [f"sampling.in_biome_share={bad}"])
    assert load_train_config("paper").sampling.in_biome_share is None
