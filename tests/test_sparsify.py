"""`fewshot sparsify`: the paper's labelling rules, on synthetic and real (YCOR) labels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import assert_one_line_error
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter, read_dataset
from fewshot_seg.formats.images import write_rgb
from fewshot_seg.labels.sparsify import SparsifyOptions, sparsify_label

MIN_INTERIOR = 400


def near_boundary(dense: np.ndarray, margin: int) -> np.ndarray:
    """Pixels with another value (class or 255) within ``margin`` px (Euclidean).

    Computed offset by offset; outside the image is no boundary.
    """
    h, w = dense.shape
    near = dense == 255
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            if dy * dy + dx * dx > margin * margin:
                continue
            a = dense[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
            b = dense[max(0, dy) : h - max(0, -dy), max(0, dx) : w - max(0, -dx)]
            near[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)] |= a != b
    return near


def check_rules(dense: np.ndarray, sparse: np.ndarray, options: SparsifyOptions) -> None:
    labelled = sparse != 255
    np.testing.assert_array_equal(sparse[labelled], dense[labelled])  # a subset
    assert not (labelled & near_boundary(dense, options.margin)).any()
    assert labelled.mean() <= options.max_labeled
    interior = ~near_boundary(dense, options.margin)
    for c in np.unique(dense[dense != 255]):
        if (interior & (dense == c)).sum() >= MIN_INTERIOR:
            assert (sparse == c).any(), f"class {c} lost its label"


def scene(seed: int = 0) -> np.ndarray:
    """A synthetic outdoor scene: sky, ground, grass, a rock, a puddle, a void hood."""
    h, w = 120, 200
    rng = np.random.default_rng(seed)
    dense = np.zeros((h, w), np.uint8)  # ground
    dense[:40] = 5  # sky
    dense[40:70, :120] = 1  # grass
    dense[40:90, 150:] = 2  # vegetation
    yy, xx = np.mgrid[0:h, 0:w]
    dense[np.hypot(yy - 85, xx - 60) < 9 + rng.integers(0, 3)] = 3  # a rock
    dense[np.hypot((yy - 100) * 2, xx - 130) < 22] = 4  # a puddle
    dense[112:] = 255  # the hood
    return dense


@pytest.mark.parametrize("margin", [0, 2, 4])
def test_rules_on_synthetic_scene(margin):
    options = SparsifyOptions(max_labeled=0.3, margin=margin, seed=1)
    dense = scene()
    sparse = sparsify_label(dense, options, np.random.default_rng(5))
    check_rules(dense, sparse, options)
    assert (sparse != 255).mean() > 0.15  # it uses the budget, not a token label


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    margin=st.integers(0, 4),
    max_labeled=st.floats(0.02, 0.6),
    grid=st.tuples(st.integers(2, 7), st.integers(2, 9)),
)
def test_rules_hold_on_random_scenes(seed, margin, max_labeled, grid):
    rng = np.random.default_rng(seed)
    coarse = rng.choice(np.array([0, 1, 2, 3, 4, 5, 255], np.uint8), size=grid)
    height, width = int(rng.integers(20, 90)), int(rng.integers(20, 120))
    dense = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_NEAREST)
    options = SparsifyOptions(max_labeled=max_labeled, margin=margin)
    sparse = sparsify_label(dense, options, np.random.default_rng(seed))
    check_rules(dense, sparse, options)


def test_coarse_blobs_and_minorities_first():
    dense = scene()
    sparse = sparsify_label(dense, SparsifyOptions(), np.random.default_rng(0))
    labelled = sparse != 255
    components, count = ndimage.label(labelled)
    assert labelled.sum() / count > 60  # blobs, not scattered pixels
    share = {c: (sparse == c).sum() / (dense == c).sum() for c in range(6)}
    # The rock and the puddle get a larger share of their pixels than ground and sky, and
    # the open classes are mostly left out.
    assert min(share[3], share[4]) > 1.5 * max(share[0], share[5])
    assert max(share[0], share[1], share[5]) < 0.5
    # Surroundings first: labels of the open classes lie closer to the minorities than
    # the same brush gives without the preference (no class counted as a minority).
    distance = ndimage.distance_transform_edt(~np.isin(dense, [3, 4]))
    plain = sparsify_label(dense, SparsifyOptions(minority_share=0.0), np.random.default_rng(0))
    open_classes = np.isin(dense, [0, 1, 5])
    near = distance[(sparse != 255) & open_classes].mean()
    assert near < 0.9 * distance[(plain != 255) & open_classes].mean()
    assert near < 0.85 * distance[open_classes].mean()


def test_budget_is_a_hard_cap_and_deterministic():
    dense = scene(2)
    options = SparsifyOptions(max_labeled=0.05, margin=1)
    a = sparsify_label(dense, options, np.random.default_rng(3))
    b = sparsify_label(dense, options, np.random.default_rng(3))
    c = sparsify_label(dense, options, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    check_rules(dense, a, options)
    assert (a != 255).sum() <= int(0.05 * dense.size)


def test_tiny_classes_and_empty_images():
    dense = np.full((30, 30), 255, np.uint8)
    assert (sparsify_label(dense, SparsifyOptions(), np.random.default_rng(0)) == 255).all()
    dense[:] = 2
    dense[10:13, 10:13] = 3  # 9 px: no interior at margin 2, never labelled
    sparse = sparsify_label(dense, SparsifyOptions(), np.random.default_rng(0))
    assert not (sparse == 3).any() and (sparse == 2).any()
    check_rules(dense, sparse, SparsifyOptions())


def make_dense_dataset(path, labels):
    with DatasetWriter(path, DatasetInfo("toy", "offroad6", biome="desert")) as writer:
        for i, label in enumerate(labels):
            write_rgb(writer.root / f"images/s{i}.png", np.zeros((*label.shape, 3), np.uint8))
            writer.add(
                id=f"s{i}",
                image=f"images/s{i}.png",
                label=writer.write_label(f"s{i}", label),
                split="train",
            )


@pytest.mark.slow
def test_cli_seed_workers_and_manifest(tmp_path, cli):
    make_dense_dataset(tmp_path / "dense", [scene(0), scene(1), scene(2)])
    args = ["--max-labeled", "0.2", "--margin", "3", "--seed", "7"]
    one = cli("sparsify", tmp_path / "dense", tmp_path / "one", *args, "--workers", "1")
    two = cli("sparsify", tmp_path / "dense", tmp_path / "two", *args, "--workers", "2")
    other = cli("sparsify", tmp_path / "dense", tmp_path / "other", "--seed", "8")
    assert one.code == two.code == other.code == 0, one.stderr + two.stderr + other.stderr
    a, b, c = (read_dataset(tmp_path / n) for n in ("one", "two", "other"))
    assert list(a.manifest["split"]) == ["train"] * 3 and a.info.biome == "desert"
    assert a.info.extra["sparsify"]["margin"] == 3 and a.info.extra["sparsify"]["seed"] == 7
    dense = read_dataset(tmp_path / "dense")
    options = SparsifyOptions(max_labeled=0.2, margin=3)
    for sd, sa, sb, sc in zip(dense.samples(), a.samples(), b.samples(), c.samples(), strict=True):
        la = a.read_label(sa)
        np.testing.assert_array_equal(la, b.read_label(sb))  # independent of workers
        assert not np.array_equal(la, c.read_label(sc))
        check_rules(dense.read_label(sd), la, options)
        assert sa.image.read_bytes() == sd.image.read_bytes()


def test_cli_bad_input(tmp_path, cli):
    make_dense_dataset(tmp_path / "dense", [scene(0)])
    assert_one_line_error(
        cli("sparsify", tmp_path / "dense", tmp_path / "o", "--max-labeled", "1.5"),
        "--max-labeled",
    )
    assert_one_line_error(
        cli("sparsify", tmp_path / "dense", tmp_path / "o", "--margin", "-1"), "--margin"
    )
    assert_one_line_error(cli("sparsify", tmp_path / "nope", tmp_path / "o"), "nope")
    bad = tmp_path / "dense" / "labels" / "s0.png"
    bad.write_bytes(b"junk")
    assert_one_line_error(cli("sparsify", tmp_path / "dense", tmp_path / "o"), "s0.png")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_sparsify_real_ycor(tmp_path, ycor_root, cli):
    from fewshot_seg.labels.remap import RemapOptions, remap_dataset

    remap_dataset("yamaha", ycor_root, tmp_path / "dense", options=RemapOptions(sample=4, seed=3))
    result = cli(
        "sparsify",
        tmp_path / "dense",
        tmp_path / "sparse",
        "--max-labeled",
        "0.30",
        "--margin",
        "2",
        "--seed",
        "0",
    )
    assert result.code == 0, result.stderr
    dense, sparse = read_dataset(tmp_path / "dense"), read_dataset(tmp_path / "sparse")
    options = SparsifyOptions(max_labeled=0.30, margin=2)
    fractions = []
    for sd, ss in zip(dense.samples(), sparse.samples(), strict=True):
        d, s = dense.read_label(sd), sparse.read_label(ss)
        check_rules(d, s, options)
        fractions.append((s != 255).mean())
    assert 0.15 < np.mean(fractions) <= 0.30
    stats = cli("stats", tmp_path / "sparse")
    assert stats.code == 0 and "ycor" in stats.stdout
