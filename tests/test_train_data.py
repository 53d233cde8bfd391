"""Training data.

Generated colour-coded datasets (used by the other training tests), augmentation that keeps 255
where it adds pixels, seeded sampling, class weights, the loss.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fewshot_seg.core.ontology import IGNORE_INDEX
from tests.support.datasets import make_color_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_crop_padding_and_resize_keep_labels_honest():
    from fewshot_seg.train.config import AugmentConfig
    from fewshot_seg.train.data import augment, random_crop, rescale

    image = np.full((10, 12, 3), 200, dtype=np.uint8)
    label = np.tile(np.arange(4, dtype=np.uint8), (10, 3))
    out_image, out_label = random_crop(image, label, crop=(16, 14), rng=np.random.default_rng(0))
    assert out_label.shape == (14, 16) and out_image.shape == (14, 16, 3)
    # Padding adds 255 labels and black pixels, nothing else.
    assert (out_label == IGNORE_INDEX).sum() == 16 * 14 - 10 * 12
    assert ((out_label == IGNORE_INDEX) == (out_image[..., 0] == 0)).all()
    big_image, big_label = rescale(image, label, (36, 30))  # fits 36x30 keeping the aspect
    assert big_label.shape == (30, 36)
    assert set(np.unique(big_label)) <= set(range(4))  # nearest neighbour: no new values
    config = AugmentConfig(scale=(24, 20), ratio_range=(0.5, 2.0), crop=(8, 8), crop_prob=1.0)
    first = augment(image, label, config=config, rng=np.random.default_rng([0, 1, 2]))
    again = augment(image, label, config=config, rng=np.random.default_rng([0, 1, 2]))
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert first[1].shape == (8, 8)


def test_samples_are_seeded_per_epoch_and_index(tmp_path):
    from fewshot_seg.formats.dataset import read_dataset
    from fewshot_seg.train.config import AugmentConfig
    from fewshot_seg.train.data import SegmentationSamples

    dataset = read_dataset(make_color_dataset(tmp_path / "d", n=3))
    samples = dataset.samples()
    config = AugmentConfig(scale=(32, 32), ratio_range=(0.5, 2.0), crop=(16, 16), crop_prob=1.0)
    data = SegmentationSamples(
        [s.image for s in samples], [s.label for s in samples], 6, augment=config, seed=7
    )
    a, b = data[(3, 1)], data[(3, 1)]
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert a[0].dtype == torch.uint8 and a[0].shape == (16, 16, 3) and a[1].shape == (16, 16)
    differs = [not torch.equal(data[(e, 1)][0], a[0]) for e in range(4, 8)]
    assert any(differs)


def test_epoch_sampler_shards_cover_every_sample():
    from fewshot_seg.train.data import EpochSampler

    shards = [EpochSampler(7, seed=1, rank=r, world_size=2) for r in range(2)]
    for s in shards:
        s.set_epoch(4)
    keys = [list(s) for s in shards]
    assert len(keys[0]) == len(keys[1]) == 4
    assert {i for k in keys for _, i in k} == set(range(7))
    assert all(e == 4 for k in keys for e, _ in k)
    again = EpochSampler(7, seed=1, rank=0, world_size=2)
    again.set_epoch(4)
    assert list(again) == keys[0]
    again.set_epoch(5)
    assert list(again) != keys[0]


def test_pad_collate_and_normalise():
    from fewshot_seg.train.data import normalise_batch, pad_collate

    a = (torch.full((4, 5, 3), 255, dtype=torch.uint8), torch.zeros((4, 5), dtype=torch.uint8))
    b = (torch.full((6, 3, 3), 255, dtype=torch.uint8), torch.ones((6, 3), dtype=torch.uint8))
    images, labels, sizes = pad_collate([a, b])
    assert images.shape == (2, 3, 6, 5) and labels.shape == (2, 6, 5)
    assert sizes.tolist() == [[4, 5], [6, 3]]
    assert (labels[0, 4:] == IGNORE_INDEX).all() and (labels[1, :, 3:] == IGNORE_INDEX).all()
    x = normalise_batch(images, sizes, mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5))
    assert x.is_contiguous() and x.dtype == torch.float32
    assert torch.allclose(x[0, :, :4, :5], torch.ones(3, 4, 5))  # (1 - 0.5) / 0.5
    assert (x[0, :, 4:] == 0).all() and (x[1, :, :, 3:] == 0).all()  # padding is 0


def test_pad_collate_same_size_keeps_channels_and_pixels():
    from fewshot_seg.train.data import normalise_batch, pad_collate

    rng = np.random.default_rng(0)
    pairs = [
        (
            torch.from_numpy(rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)),
            torch.from_numpy(rng.integers(0, 6, (7, 9), dtype=np.uint8)),
        )
        for _ in range(3)
    ]
    images, labels, sizes = pad_collate(pairs)
    assert images.shape == (3, 3, 7, 9) and sizes.tolist() == [[7, 9]] * 3
    for i, (image, label) in enumerate(pairs):
        assert torch.equal(images[i], image.permute(2, 0, 1))
        assert torch.equal(labels[i], label)
    mean, std = (0.2, 0.4, 0.6), (0.1, 0.2, 0.3)
    x = normalise_batch(images, sizes, mean=mean, std=std)
    expected = torch.stack([image.permute(2, 0, 1).float() / 255 for image, _ in pairs])
    expected = (expected - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)
    assert x.is_contiguous() and torch.allclose(x, expected, atol=1e-5)


# --------------------------------------------------------------------------- weights, loss


def test_median_frequency_weights_hand_computed(tmp_path):
    from fewshot_seg.formats.images import write_label
    from fewshot_seg.train.class_weights import label_statistics, median_frequency_weights

    # image 1: 6 px class 0, 2 px class 1, 8 px 255; image 2: 4 px class 1, 4 px class 2
    one = np.array([[0] * 6 + [1] * 2 + [255] * 8], dtype=np.uint8)
    two = np.array([[1] * 4 + [2] * 4], dtype=np.uint8)
    write_label(tmp_path / "1.png", one)
    write_label(tmp_path / "2.png", two)
    counts, presence = label_statistics([tmp_path / "1.png", tmp_path / "2.png"], 4)
    assert counts.tolist() == [6, 6, 4, 0]
    assert presence.tolist() == [8, 16, 8, 0]  # labelled pixels only, 255 is not counted
    # freq = [6/8, 6/16, 4/8] = [0.75, 0.375, 0.5]; median 0.5
    weights = median_frequency_weights(counts, presence)
    np.testing.assert_allclose(weights, [0.5 / 0.75, 0.5 / 0.375, 1.0, 0.0])


def test_loss_averages_over_labelled_pixels_only():
    """Each ``loss.normalise_by``, by hand; the default is torch's own weighted mean."""
    import torch.nn.functional as F

    from fewshot_seg.train.loss import weighted_cross_entropy

    generator = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 4, 6, 6, generator=generator)
    dense = torch.randint(0, 4, (2, 6, 6), generator=generator)
    sparse = dense.clone()
    sparse[:, :, 2:] = IGNORE_INDEX  # two thirds unlabelled
    weights = torch.tensor([1.0, 2.0, 0.5, 3.0])
    picked = logits.permute(0, 2, 3, 1)[:, :, :2].reshape(-1, 4)
    labels = dense[:, :, :2].reshape(-1)
    per_pixel = -torch.log_softmax(picked, 1)[torch.arange(len(labels)), labels]
    weighted = (weights[labels] * per_pixel).sum()
    # class_weights (the default): sum w CE / sum w, torch's and mmseg >= 1.2's weighted mean
    expected = weighted / weights[labels].sum()
    assert torch.allclose(weighted_cross_entropy(logits, sparse, weights), expected)
    torch_mean = F.cross_entropy(logits, sparse, weight=weights, ignore_index=IGNORE_INDEX)
    assert torch.allclose(weighted_cross_entropy(logits, sparse, weights), torch_mean)
    by_count = weighted_cross_entropy(logits, sparse, weights, normalise_by="labelled_pixels")
    assert torch.allclose(by_count, weighted / len(labels))
    by_all = weighted_cross_entropy(logits, sparse, weights, normalise_by="all_pixels")
    assert torch.allclose(by_all, weighted / sparse.numel())
    # Densities differ, the scale of the loss does not shrink with sparsity.
    for normalise_by in ("class_weights", "labelled_pixels"):
        unweighted = weighted_cross_entropy(logits, sparse, None, normalise_by=normalise_by)
        assert torch.allclose(unweighted, per_pixel.mean())
    empty = torch.full_like(dense, IGNORE_INDEX)
    logits.requires_grad_(True)
    for normalise_by in ("class_weights", "labelled_pixels", "all_pixels"):
        zero = weighted_cross_entropy(logits, empty, weights, normalise_by=normalise_by)
        zero.backward()
        assert zero.item() == 0.0 and torch.isfinite(logits.grad).all()


# --------------------------------------------------------------------------- composition


def test_in_biome_shots_split_80_20_with_a_seed(tmp_path):
    from fewshot_seg.train.composition import compose

    out = make_color_dataset(tmp_path / "out", n=6, splits=("train", "val"))
    inside = make_color_dataset(tmp_path / "in", n=30, seed=1)
    comp = compose([out], in_biome=inside, shots=10, seed=3)
    in_train = [i for i in comp.of_role("train") if i.origin == "in_biome"]
    in_val = [i for i in comp.of_role("val") if i.origin == "in_biome"]
    assert len(in_train) == 8 and len(in_val) == 2
    assert len([i for i in comp.of_role("train") if i.origin == "out_of_biome"]) == 3
    assert all(i.origin == "in_biome" for i in comp.of_role("val"))  # selection by in-biome val
    again = compose([out], in_biome=inside, shots=10, seed=3)
    assert [i.sample.id for i in again.items] == [i.sample.id for i in comp.items]
    other = compose([out], in_biome=inside, shots=10, seed=4)
    assert {i.sample.id for i in other.items} != {i.sample.id for i in comp.items}
    assert "role,origin,dataset,id,image,label,biome" in comp.to_csv().splitlines()[0]


def test_palette_grey_16_bit_and_disguised_label_pngs_read_as_pil_reads_them(tmp_path):
    """The one label reader (formats.images.read_label, OpenCV's fast path for grey PNGs).

    Written by PIL, the values PIL reads back: palette indices (not their colours), grey, 16
    bit; a JPEG named .png is refused whatever its name (as before the fast path).
    """
    from PIL import Image

    from fewshot_seg.core.errors import FewshotError
    from fewshot_seg.formats.images import read_label

    values = np.array([[0, 1], [2, 255]], dtype=np.uint8)
    image = Image.fromarray(values, mode="P")
    image.putpalette([200, 0, 0, 0, 200, 0, 0, 0, 200] + [7, 7, 7] * 253)
    image.save(tmp_path / "p.png")
    assert np.array_equal(read_label(tmp_path / "p.png"), values)
    Image.fromarray(values, mode="L").save(tmp_path / "l.png")
    grey = read_label(tmp_path / "l.png")
    assert grey.dtype == np.uint8 and np.array_equal(grey, values)
    wide = np.array([[0, 300], [65535, 7]], dtype=np.uint16)
    Image.fromarray(wide).save(tmp_path / "w.png")
    assert np.array_equal(read_label(tmp_path / "w.png"), wide)
    Image.fromarray(values, mode="L").save(tmp_path / "j.png", format="JPEG")
    with pytest.raises(FewshotError, match="JPEG"):
        read_label(tmp_path / "j.png")


def test_resolve_workers_uses_the_cores_the_step_leaves_free(monkeypatch):
    from fewshot_seg.train.data import resolve_workers

    cpu, gpu = torch.device("cpu"), torch.device("cuda", 0)
    monkeypatch.setattr("os.sched_getaffinity", lambda _: set(range(8)), raising=False)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 8)
    assert resolve_workers("auto", cpu) == 0  # the step's threads take every core
    assert resolve_workers(3, cpu) == 3  # a number is kept as given
    monkeypatch.setattr(torch, "get_num_threads", lambda: 6)
    assert resolve_workers("auto", cpu) == 2
    assert resolve_workers("auto", gpu) == 7
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "4")  # 4 processes share the 8 cores
    assert resolve_workers("auto", gpu) == 1


def test_bad_workers_setting_is_a_config_error():
    from fewshot_seg.core.errors import FewshotError
    from fewshot_seg.train import load_train_config

    assert load_train_config("paper").workers == "auto"
    for bad in ("workers=some", "workers=-1", "workers=1.5"):
        with pytest.raises(FewshotError, match="workers"):
            load_train_config("tiny", [bad])
