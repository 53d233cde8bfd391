"""The paper's four biomes (Table 2).

Composition of the sparse labels, kinds of obstacle and water, appearance that varies between
objects and views.
"""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.synth.biomes import (
    LOG,
    OBSTACLE,
    PAPER_BIOMES,
    WATER,
    get_biome,
    paper_composition,
)

#: docs/synth.md states each biome within 5 points of its Table 2 row over 100 images at
#: the default 320x240 for any seed (measured there on 9-12 seeds: at most 4.6). The test
#: renders its 100 images at 160x120 (a quarter of the pixels: about 15 s for the four
#: biomes) and keeps the documented bound: over seeds 0-11 at that size the largest
#: deviation of any class was mojave 3.1, paso_robles 3.9, san_diego 2.9 and chaparral 4.1
#: points (the test's seed 3: 2.4). At 30 images (three worlds) a biome's share still
#: swings by up to 11.6 points between seeds, too loose a bound to catch much.
TEST_IMAGES = 100
TEST_SIZE = (160, 120)
BOUND = 5.0


@pytest.fixture(scope="module")
def paper_biome_datasets(tmp_path_factory):
    from fewshot_seg.synth.dataset import DatasetOptions, write_synth_dataset

    root = tmp_path_factory.mktemp("paper_biomes")
    for name in PAPER_BIOMES:
        write_synth_dataset(
            root / name,
            biome=name,
            images=TEST_IMAGES,
            seed=3,
            options=DatasetOptions(size=TEST_SIZE, workers=1),
        )
    return root


def test_the_four_paper_biomes_are_presets():
    assert set(PAPER_BIOMES) == {"mojave", "paso_robles", "san_diego", "chaparral"}
    assert set(paper_composition()) == set(PAPER_BIOMES)
    for name in PAPER_BIOMES:
        assert get_biome(name).name == name


@pytest.mark.slow
def test_sparse_composition_matches_table_2(paper_biome_datasets):
    from fewshot_seg.labels.stats import dataset_stats

    table = dataset_stats([paper_biome_datasets / b / "sparse6" for b in PAPER_BIOMES])
    for biome, row in paper_composition().items():
        assert table.loc[biome, "images"] == TEST_IMAGES
        assert table.loc[biome, "labelled_pct"] < 30.5  # sparse: under 30% of the pixels
        for cls, share in row.items():
            measured = table.loc[biome, f"{cls}_pct"]
            assert abs(measured - share) <= BOUND, (biome, cls, measured, share)
    # The hazards are common where the paper has them: chaparral is the water biome,
    # Mojave and chaparral the obstacle biomes.
    assert table.loc["chaparral", "water_pct"] > 20
    assert table.loc["mojave", "obstacle_pct"] > 4 and table.loc["chaparral", "obstacle_pct"] > 3


def test_chaparral_has_several_kinds_of_obstacle_and_water():
    from fewshot_seg.synth.generate import generate_world

    world = generate_world(get_biome("chaparral"), seed=1)
    kinds = {o["kind"] for o in world.objects.values() if o["class"] in (OBSTACLE, LOG)}
    assert {"rock", "log", "post", "rail"} <= kinds
    wet = np.isfinite(world.water) & (world.water > world.height)
    x, y = world.grid_xy()
    on_trail = world.trail.distance(x, y) < world.trail.width / 2
    # Creeks and flooded flats cover a real share of the land, on and off the trail
    # (puddles alone would be a few square metres on the trail).
    assert 0.1 < wet.mean() < 0.6
    assert wet[on_trail].any() and wet[~on_trail].mean() > 0.1


@pytest.mark.slow
def test_objects_and_water_vary_in_colour(paper_biome_datasets):
    """Two rocks of one biome differ in colour.

    And water spans from ground-like turbid brown to sky-bright: neither is one colour a
    per-pixel classifier could threshold.
    """
    from fewshot_seg.formats.dataset import read_dataset
    from fewshot_seg.formats.images import read_rgb

    data = read_dataset(paper_biome_datasets / "chaparral" / "dense")
    colours: dict[int, list[np.ndarray]] = {OBSTACLE: [], WATER: []}
    for sample in data.samples():
        rgb = read_rgb(data.root / sample.image).astype(np.float32)
        label = data.read_label(sample)
        for cls in colours:
            if (label == cls).sum() > 50:
                colours[cls].append(rgb[label == cls].mean(axis=0))
    for cls, means in colours.items():
        means = np.array(means)
        assert len(means) >= 5, cls
        # The spread of the mean colour between images is tens of grey levels.
        assert means.mean(axis=1).std() > 8, (cls, means.mean(axis=1).std())


def test_a_flooding_biome_keeps_its_share_of_the_land_by_the_trail_under_water():
    """Chaparral's flooded flats fill the low ground until ``flood`` of the trail's land is wet.

    Flooding a fixed share of the whole field left the land within 3 m of the trail from 31 %
    to 62 % wet between worlds; now every world's trail corridor holds about the same share.
    """
    from fewshot_seg.synth.generate import generate_world
    from fewshot_seg.synth.terrain import FLOOD_CORRIDOR_M

    biome = get_biome("chaparral")
    shares = []
    for seed in range(4):
        world = generate_world(biome, seed=seed)
        wet = np.isfinite(world.water) & (world.water > world.height)
        x, y = world.grid_xy()
        shares.append(float(wet[world.trail.distance(x, y) < FLOOD_CORRIDOR_M].mean()))
    # The flats' edge is soft (a carved basin fills where it is deeper than the water's
    # level below the banks), so the share lands near the target, not on it.
    # (measured 0.367-0.374 over seeds 0-7; within 3 m of the trail 0.37-0.42, before 0.31-0.62)
    assert np.allclose(shares, biome.flood, atol=0.03), shares
    assert max(shares) - min(shares) < 0.02, shares
