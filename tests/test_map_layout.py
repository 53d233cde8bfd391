"""The compact voxel layout (map folder version 2) against the version-1 map of the same log.

``tests/fixtures/map_v1`` was made by the code before the layout changed (float32 ranges,
every class's confidence as uint16; ``tests/support/reference_map.py``). Today's map of the
same log must hold the same voxels with the same hits, and the same classes and ranges to the
stored precision: ranges to the centimetre (rounded: within 0.5 cm), confidences within
1e-4. A class may differ only where two measurements of different classes lie within the
same centimetre (version 1 kept the closer one, version 2 the first): a genuine near-tie,
whose share is bounded; there the range and confidence still agree.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from fewshot_seg.formats.map_folder import FORMAT_VERSION, read_voxels
from fewshot_seg.mapping.build_map import MapOptions, build_map
from tests.support.reference_map import FIXTURE, VARIANTS, reference_log

#: Of the semantic voxels, at most this share may change class for a tie in range.
MAX_RANGE_TIE_SHARE = 0.002


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return reference_log(tmp_path_factory.mktemp("reference") / "log")


@pytest.mark.parametrize(("variant", "window"), VARIANTS)
def test_map_equals_the_version_1_map_voxel_for_voxel(
    log: Path, tmp_path: Path, variant: str, window: float
) -> None:
    out = tmp_path / variant
    # The fixture predates the surface rule (docs/mapping.md, "Surface classes"), which
    # changes what the map holds, not how it is stored: compared without it.
    build_map(log, out, MapOptions(window=window, surface_height=None))
    old, new = read_voxels(FIXTURE / variant), read_voxels(out)
    flushed = [
        yaml.safe_load((folder / "map.yaml").read_text())["tiles_flushed"]
        for folder in (out, FIXTURE / variant)
    ]
    assert flushed[0] == flushed[1]
    index = ["ix", "iy", "iz"]
    np.testing.assert_array_equal(new[index].to_numpy(), old[index].to_numpy())
    np.testing.assert_array_equal(new["hits"].to_numpy(), old["hits"].to_numpy())
    seen = old["class"].to_numpy() >= 0
    assert seen.sum() > 10_000
    np.testing.assert_array_equal(new["class"].to_numpy() >= 0, seen)
    np.testing.assert_allclose(
        new["range"].to_numpy()[seen], old["range"].to_numpy()[seen], rtol=0, atol=0.005 + 1e-5
    )
    assert np.isnan(new["range"].to_numpy()[~seen]).all()
    np.testing.assert_allclose(
        new["confidence"].to_numpy()[seen],
        old["confidence"].to_numpy()[seen],
        rtol=0,
        atol=1e-4,
    )
    changed = new["class"].to_numpy() != old["class"].to_numpy()
    assert changed.sum() <= MAX_RANGE_TIE_SHARE * seen.sum(), (
        f"{changed.sum()} of {seen.sum()} semantic voxels changed class"
    )


def test_version_2_columns_and_version_1_still_read(log: Path, tmp_path: Path) -> None:
    old = read_voxels(FIXTURE / "default")
    assert "conf_grass" in old.columns and "confidence" in old.columns
    seen = old["class"] >= 0
    conf = old.filter(like="conf_").to_numpy()
    np.testing.assert_array_equal(
        old.loc[seen, "confidence"].to_numpy(), conf[seen.to_numpy()].max(axis=1)
    )
    assert old.loc[~seen, "confidence"].isna().all()
    subset = read_voxels(FIXTURE / "default", columns=["ix", "class", "confidence"])
    assert list(subset.columns) == ["ix", "class", "confidence"]
    pd.testing.assert_series_equal(subset["confidence"], old["confidence"])
    assert "format" not in yaml.safe_load((FIXTURE / "default" / "map.yaml").read_text())

    build_map(log, tmp_path / "map")
    assert yaml.safe_load((tmp_path / "map" / "map.yaml").read_text())["format"] == FORMAT_VERSION
    names = pq.read_schema(tmp_path / "map" / "voxels.parquet").names
    assert "confidence" in names and not [n for n in names if n.startswith("conf_")]
