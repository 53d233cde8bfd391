"""The classes a map may hold: the ontology says which (sky may not), fusion drops the rest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from fewshot_seg.core.ontology import load_ontology, ontology_from_dict
from fewshot_seg.mapping.class_roles import keep_map_classes
from fewshot_seg.mapping.fusion import FUSION_METHODS
from fewshot_seg.mapping.voxel_map import VoxelMap


def test_the_shipped_ontologies_keep_sky_off_the_map():
    for name in ("offroad6", "ours10", "rellis", "yamaha"):
        ontology = load_ontology(name)
        assert ontology.off_map == ("sky",), name
        assert not ontology.map_classes[ontology.index("sky")]
        assert ontology.map_classes.sum() == len(ontology) - 1
    # The flag survives a checkpoint's copy of the ontology (to_dict -> from_dict).
    again = ontology_from_dict(load_ontology("offroad6").to_dict())
    assert again.off_map == ("sky",)


def test_an_ontology_without_the_key_may_map_every_class():
    ontology = ontology_from_dict({"name": "two", "classes": [{"name": "a"}, {"name": "b"}]})
    assert ontology.off_map == () and ontology.map_classes.all()


def test_keep_map_classes_by_hand():
    mappable = np.array([True, True, False])
    probs = np.array(
        [
            [0.6, 0.2, 0.2],  # mappable argmax: renormalised over a, b
            [0.1, 0.3, 0.6],  # sky wins: a hit without a class
            [np.nan, np.nan, np.nan],  # no camera saw it
            [0.2, 0.8, 0.0],
        ],
        np.float32,
    )
    out, dropped = keep_map_classes(probs.copy(), mappable)
    assert dropped == 1
    np.testing.assert_allclose(out[0], [0.75, 0.25, 0.0], rtol=1e-6)
    assert np.isnan(out[1]).all() and np.isnan(out[2]).all()
    np.testing.assert_allclose(out[3], [0.2, 0.8, 0.0], rtol=1e-6)
    # Every class mappable: unchanged.
    same, none = keep_map_classes(probs.copy(), np.ones(3, bool))
    np.testing.assert_array_equal(np.isnan(same), np.isnan(probs))
    assert none == 0


@pytest.mark.slow
def test_a_map_never_holds_sky_even_where_the_cameras_say_sky(popup_log: Path, tmp_path: Path):
    """Semantics that call every pixel sky at 0.9: the map keeps the geometry, no class."""
    import shutil

    from conftest import run_cli

    log = tmp_path / "log"
    shutil.copytree(popup_log, log)
    sky = load_ontology("offroad6").index("sky")
    files = sorted((log / "semantics" / "front").glob("*.npy"))
    for path in files[: len(files) // 2]:  # the first half of the drive: sky everywhere
        probs = np.load(path)
        probs[:] = 0.02
        probs[sky] = 0.9
        np.save(path, probs)
    result = run_cli("map", log, "--out", tmp_path / "map")
    assert result.code == 0, result.stderr
    voxels = pd.read_parquet(tmp_path / "map" / "voxels.parquet")
    assert len(voxels) and (voxels["class"] != sky).all()
    # A voxel seen only by sky pixels has no semantics (NaN probabilities, class -1); one
    # seen in the drive's second half has its classes, never sky's share.
    assert (voxels["class"] >= 0).any()
    meta = yaml.safe_load((tmp_path / "map" / "map.yaml").read_text())
    assert meta["points"]["off_map_class"] > 0


@pytest.mark.parametrize("method", FUSION_METHODS)
def test_the_fusion_kernel_restricts_classes_as_keep_map_classes(method: str) -> None:
    """``integrate(map_classes=...)`` is ``keep_map_classes`` then ``integrate``."""
    rng = np.random.default_rng(3)
    points = rng.uniform(-5, 5, (4000, 3))
    probs = rng.dirichlet(np.full(4, 0.5), len(points)).astype(np.float32)
    probs[::9] = np.nan
    mappable = np.array([True, True, False, True])
    inside, outside = VoxelMap(1.0, 4, method), VoxelMap(1.0, 4, method)
    inside.integrate(points, np.zeros(3), probs, skip_class=3, map_classes=mappable)
    restricted, dropped = keep_map_classes(probs.copy(), mappable)
    outside.integrate(points, np.zeros(3), restricted, skip_class=3)
    assert inside.off_map == dropped > 100
    a, b = inside.state(), outside.state()
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_array_equal(a.hits, b.hits)
    np.testing.assert_array_equal(a.range, b.range)
    if method == "range":
        np.testing.assert_allclose(a.conf, b.conf, atol=1)  # one step of the packed label
    else:
        np.testing.assert_allclose(a.conf, b.conf, atol=1e-4)
