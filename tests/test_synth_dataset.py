"""`fewshot synth dataset`.

Dense ours10 / offroad6 folders, sparse folders by the sparsify rules, determinism, bad input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, tree_digest

from fewshot_seg.formats.dataset import read_dataset


@pytest.fixture(scope="module")
def synth_dataset(tmp_path_factory) -> Path:
    from conftest import run_cli

    out = tmp_path_factory.mktemp("synth") / "grassland"
    result = run_cli(
        "synth",
        "dataset",
        out,
        "--biome",
        "grassland",
        "--images",
        "20",
        "--seed",
        "1",
        "--size",
        "96x64",
        "--workers",
        "1",
    )
    assert result.code == 0, result.stderr
    assert "dense: 20" in result.stdout
    return out


def test_dense_folders_in_both_ontologies(synth_dataset):
    from fewshot_seg.synth.segmenter_sim import ours10_to_offroad6

    dense = read_dataset(synth_dataset / "dense")
    dense6 = read_dataset(synth_dataset / "dense6")
    assert dense.info.ontology == "ours10" and dense6.info.ontology == "offroad6"
    assert len(dense) == len(dense6) == 20
    assert set(dense.manifest["biome"]) == {"grassland"}
    assert set(dense.manifest["split"]) == {"train", "val", "test"}
    classes = set()
    for a, b in zip(dense.samples(), dense6.samples(), strict=True):
        label = dense.read_label(a)
        assert label.shape == (64, 96)
        assert (label != 255).all()  # dense: every pixel labelled
        np.testing.assert_array_equal(dense6.read_label(b), ours10_to_offroad6(label))
        classes |= set(np.unique(label).tolist())
    # A grassland drive shows at least trail or ground, grass, vegetation and sky.
    assert {2, 9} <= classes and len(classes) >= 5


def test_sparse_folders_follow_the_sparsify_rules(synth_dataset):
    dense = read_dataset(synth_dataset / "dense")
    sparse = read_dataset(synth_dataset / "sparse")
    sparse6 = read_dataset(synth_dataset / "sparse6")
    assert sparse.info.ontology == "ours10" and sparse6.info.ontology == "offroad6"
    for d, s, s6 in zip(dense.samples(), sparse.samples(), sparse6.samples(), strict=True):
        full, coarse, coarse6 = dense.read_label(d), sparse.read_label(s), sparse6.read_label(s6)
        labelled = coarse != 255
        assert 0 < labelled.mean() <= 0.30 + 1e-9
        np.testing.assert_array_equal(coarse[labelled], full[labelled])  # a subset of dense
        np.testing.assert_array_equal(coarse6 != 255, labelled)


@pytest.mark.slow
def test_same_seed_same_bytes(tmp_path, cli):
    args = ["--biome", "desert", "--images", "3", "--size", "64x48", "--no-sparse"]
    assert cli("synth", "dataset", tmp_path / "a", "--seed", "7", *args).code == 0
    assert cli("synth", "dataset", tmp_path / "b", "--seed", "7", *args).code == 0
    assert cli("synth", "dataset", tmp_path / "c", "--seed", "8", *args).code == 0
    a, b, c = tree_digest(tmp_path / "a"), tree_digest(tmp_path / "b"), tree_digest(tmp_path / "c")
    assert a == b
    assert not (tmp_path / "a" / "sparse").exists()
    images = [k for k in a if k.startswith("dense/images/")]
    assert images and all(a[k] != c[k.replace("_7_", "_8_")] for k in images)


@pytest.mark.slow
def test_biomes_look_different(tmp_path, cli):
    from fewshot_seg.formats.images import read_rgb

    means = {}
    for biome in ("desert", "forest"):
        out = tmp_path / biome
        args = ["--biome", biome, "--images", "4", "--size", "64x48", "--no-sparse"]
        assert cli("synth", "dataset", out, *args).code == 0
        ds = read_dataset(out / "dense")
        pixels = []
        for s in ds.samples():
            rgb, label = read_rgb(s.image), ds.read_label(s)
            pixels.append(rgb[label != 9])  # not sky
        means[biome] = np.concatenate(pixels).mean(0)
    # Desert sand is bright and warm, forest floor dark and green: a domain shift.
    assert means["desert"].mean() > means["forest"].mean() + 30


def test_bad_input_is_one_line(tmp_path, cli):
    result = cli("synth", "dataset", tmp_path / "x", "--biome", "tundra", "--images", "2")
    assert_one_line_error(result, "--biome", "tundra")
    result = cli("synth", "dataset", tmp_path / "x", "--biome", "forest", "--images", "0")
    assert_one_line_error(result, "--images")
    result = cli(
        "synth", "dataset", tmp_path / "x", "--biome", "forest", "--images", "2", "--size", "8x8"
    )
    assert_one_line_error(result, "--size")
    (tmp_path / "exists").mkdir()
    result = cli("synth", "dataset", tmp_path / "exists", "--biome", "forest", "--images", "1")
    assert_one_line_error(result, "exists", "already exists")
    assert not (tmp_path / "x").exists()


def _boundary_distance(dense: np.ndarray) -> np.ndarray:
    """(H, W) float32: each pixel's Euclidean distance (px) to the nearest other-class pixel."""
    import cv2

    nearest = np.full(dense.shape, np.inf, np.float32)
    for c in np.unique(dense):
        inside = (dense == c).astype(np.uint8)
        distance = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        nearest = np.where(dense == c, distance, nearest)
    return nearest


@pytest.mark.parametrize(("size", "margin"), [((320, 240), 4), ((160, 120), 2)])
def test_the_sparse_labeller_keeps_its_margin_in_the_scene_at_any_size(tmp_path, size, margin):
    """2 px at 160x120 scale with the render: 4 px at 320x240 (docs/synth.md, Table 2)."""
    from fewshot_seg.synth.dataset import DatasetOptions, sparse_margin, write_synth_dataset

    assert sparse_margin(size) == margin
    write_synth_dataset(
        tmp_path / "d",
        biome="paso_robles",
        images=2,
        seed=0,
        options=DatasetOptions(size=size, workers=1),
    )
    dense, sparse = read_dataset(tmp_path / "d" / "dense"), read_dataset(tmp_path / "d" / "sparse")
    assert sparse.info.extra["sparsify"]["margin"] == margin
    closest = []
    for d, s in zip(dense.samples(), sparse.samples(), strict=True):
        labelled = sparse.read_label(s) != 255
        assert labelled.any()
        closest.append(float(_boundary_distance(dense.read_label(d))[labelled].min()))
    # A pixel at distance > margin from every other class: the disc of radius margin fits.
    assert min(closest) > margin
    assert min(closest) <= 2 * margin + 1  # the brush reaches the interior's edge somewhere


def test_a_worlds_views_stand_one_in_each_stretch_of_its_trail():
    """With ``stretch=(k, n)`` a view stands in the k-th of n equal stretches of the trail.

    A world's n views then spread along it (the composition's spread between seeds comes
    from where the views fall); without a stretch they fall anywhere, here several into one.
    """
    from fewshot_seg.synth.biomes import get_biome
    from fewshot_seg.synth.dataset import random_view
    from fewshot_seg.synth.generate import generate_world
    from fewshot_seg.synth.noise import stream

    world = generate_world(get_biome("desert"), seed=5)
    x_min, x_max, _, _ = world.extent
    lo, hi = x_min + 25.0, x_max - 25.0  # the views' span along x (m)
    n = 8
    edges = lo + (hi - lo) * np.arange(n + 1) / n
    for k in range(n):
        x = random_view(world, stream(0, "test_stretch", k), stretch=(k, n))[0, 3]
        assert edges[k] <= x <= edges[k + 1], (k, x, edges[k : k + 2])
    anywhere = [random_view(world, stream(0, "test_stretch", k))[0, 3] for k in range(n)]
    assert len(set(np.searchsorted(edges, anywhere).tolist())) < n


def test_the_dataset_gives_each_world_every_stretch_once_in_a_shuffled_order(tmp_path, monkeypatch):
    """``write_synth_dataset`` spreads a world's views over its trail, not by index.

    Each world's ``views_per_world`` views take the stretches 0..n-1 once each, and the order
    differs from the index order (the splits go by index: the test views must not all stand
    at the trail's far end).
    """
    from fewshot_seg.synth import dataset as module

    asked: list[tuple[int, int] | None] = []
    real = module.random_view

    def recording(world, rng, *, stretch=None):
        asked.append(stretch)
        return real(world, rng, stretch=stretch)

    monkeypatch.setattr(module, "random_view", recording)
    options = module.DatasetOptions(size=(32, 24), views_per_world=4, sparse=False, workers=1)
    module.write_synth_dataset(tmp_path / "d", biome="desert", images=12, seed=0, options=options)
    assert all(s is not None and s[1] == 4 for s in asked), asked
    worlds = [[s[0] for s in asked[i : i + 4]] for i in range(0, 12, 4)]
    assert all(sorted(w) == [0, 1, 2, 3] for w in worlds), worlds
    assert any(w != [0, 1, 2, 3] for w in worlds), worlds
