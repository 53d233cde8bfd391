"""Ontologies and remap tables against docs/formats.md ("Ontologies and remaps").

The tables are written out independently here.
"""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology, load_remap, remap_from_dict

OFFROAD6 = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]
OURS10 = [
    "ground", "trail", "grass", "dry_vegetation", "lush_vegetation",
    "trunk", "log", "obstacle", "water", "sky",
]  # fmt: skip
G, GR, V, OB, W, S, X = 0, 1, 2, 3, 4, 5, 255
# docs/formats.md's remap table, column by column: raw value -> offroad6 index (X = ignore).
YAMAHA_TABLE = {0: X, 1: G, 2: GR, 3: G, 4: W, 5: OB, 6: GR, 7: V, 8: S}
RELLIS_TABLE = {
    10: G, 33: G, 23: G, 3: GR, 4: V, 19: V,
    15: OB, 9: OB, 8: OB, 5: OB, 27: OB, 34: OB, 18: OB, 17: OB, 12: OB,
    6: W, 31: W, 7: S, 0: X, 1: X, 29: X, 30: X, 32: X,
}  # fmt: skip
# 255 (unlabelled) stays unlabelled in the project's own ontology.
OURS10_TABLE = {0: G, 1: G, 2: GR, 3: V, 4: V, 5: V, 6: OB, 7: OB, 8: W, 9: S, 255: X}


def test_project_ontologies_have_the_designed_order():
    assert list(load_ontology("offroad6").classes) == OFFROAD6
    assert list(load_ontology("ours10").classes) == OURS10
    for name in ("offroad6", "ours10"):
        ontology = load_ontology(name)
        np.testing.assert_array_equal(ontology.ids, np.arange(len(ontology)))
        assert ontology.colors.shape == (len(ontology), 3)
        # Display colours must tell classes apart.
        assert len({tuple(c) for c in ontology.colors}) == len(ontology)


@pytest.mark.parametrize(
    "name,table", [("yamaha", YAMAHA_TABLE), ("rellis", RELLIS_TABLE), ("ours10", OURS10_TABLE)]
)
def test_remap_tables_are_exactly_the_design_table(name, table):
    remap = load_remap(name)
    assert remap.target.name == "offroad6"
    for raw, expected in table.items():
        assert remap.lut[raw] == expected, (name, raw)
    # Every other raw value is in no row: an error, never a silent 255.
    others = np.setdiff1d(np.arange(256), list(table))
    assert (remap.lut[others] == -1).all()


def test_apply_maps_and_rejects_unknown_values_naming_them():
    remap = load_remap("yamaha")
    raw = np.array([[0, 1, 2], [3, 7, 8]], dtype=np.uint8)
    np.testing.assert_array_equal(remap.apply(raw), [[X, G, GR], [G, V, S]])
    with pytest.raises(FewshotError, match=r"some/labels.png: .*values.*: 9, 200"):
        remap.apply(np.array([[1, 9, 200]], dtype=np.uint8), "some/labels.png")


def test_sixteen_bit_raw_values_beyond_the_table_are_unknown():
    remap = load_remap("rellis")
    raw = np.array([[3, 300]], dtype=np.uint16)
    with pytest.raises(FewshotError, match="300"):
        remap.apply(raw, "x.png")


def test_remap_yaml_errors_name_the_problem(tmp_path):
    base = {"source": "yamaha", "target": "offroad6"}
    with pytest.raises(FewshotError, match="in two rows"):
        remap_from_dict({**base, "mapping": {"ground": ["sky"], "sky": ["sky"]}}, "r.yaml")
    with pytest.raises(FewshotError, match="no class 'lava'"):
        remap_from_dict({**base, "mapping": {"lava": ["sky"]}}, "r.yaml")
    with pytest.raises(FewshotError, match="needs 'mapping'"):
        remap_from_dict(base, "r.yaml")


def test_a_new_dataset_is_yaml_only(tmp_path, monkeypatch):
    """A user-written ontology + remap pair works by path, with no code change."""
    (tmp_path / "mine.yaml").write_text(
        "name: mine\nclasses:\n  - {id: 10, name: Dirt Road, color: [1, 2, 3]}\n"
        "  - {id: 20, name: pine-tree, color: [4, 5, 6]}\n"
    )
    monkeypatch.chdir(tmp_path)
    remap = remap_from_dict(
        {"source": "mine.yaml", "target": "offroad6",
         "mapping": {"ground": ["dirt_road"], "vegetation": ["Pine Tree"]}},
        "mine_remap.yaml",
    )  # fmt: skip
    np.testing.assert_array_equal(remap.apply(np.array([[10, 20]], np.uint8)), [[G, V]])


def test_bad_ontology_yaml_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("classes: [ {name: a, color: [1,2]} ]\n")
    with pytest.raises(FewshotError, match="color must be three integers"):
        load_ontology(bad)
    bad.write_text("classes: [ {name: a\n")
    with pytest.raises(FewshotError, match="malformed YAML"):
        load_ontology(bad)


@pytest.mark.parametrize("name,unknown", [("yamaha", 9), ("rellis", 2), ("rellis", 255)])
def test_every_fast_path_rejects_unknown_values(name, unknown):
    """YCOR's ids are 0..8 (checked by a max); RELLIS-3D's have gaps (a second table)."""
    remap = load_remap(name)
    raw = np.zeros((40, 50), dtype=np.uint8)
    raw[17, 23] = unknown
    with pytest.raises(FewshotError, match=f": {unknown}$"):
        remap.apply(raw, "x.png")
    raw[17, 23] = 0
    assert remap.apply(raw, "x.png").shape == (40, 50)
