"""Ontologies and remap tables against docs/formats.md ("Ontologies and remaps").

The tables are written out independently here.
"""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology, load_remap, remap_from_dict
from tests.support.remap_tables import (
    GR,
    OB,
    OFFROAD6,
    OURS10,
    OURS10_TABLE,
    RELLIS_LIDAR_LEARNING,
    RELLIS_LIDAR_TABLE,
    RELLIS_TABLE,
    SEMANTIC_KITTI_TABLE,
    YAMAHA_TABLE,
    G,
    S,
    V,
    X,
)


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
    "name,table",
    [
        ("yamaha", YAMAHA_TABLE),
        ("rellis", RELLIS_TABLE),
        ("ours10", OURS10_TABLE),
        ("semantic_kitti", SEMANTIC_KITTI_TABLE),
        ("rellis_lidar", RELLIS_LIDAR_TABLE),
    ],
)
def test_remap_tables_are_exactly_the_design_table(name, table):
    remap = load_remap(name)
    assert remap.target.name == "offroad6"
    for raw, expected in table.items():
        assert remap.lut[raw] == expected, (name, raw)
    # Every other raw value is in no row: an error, never a silent 255.
    others = np.setdiff1d(np.arange(max(256, len(remap.lut))), list(table))
    assert (remap.lut[others[others < len(remap.lut)]] == -1).all()
    assert len(remap.lut) == max(256, max(table) + 1)


def test_lidar_ontologies_list_every_id_of_their_dataset():
    """semantic_kitti: the 34 raw ids, 0 unlabelled; rellis_lidar: the 20 LiDAR ids."""
    kitti = load_ontology("semantic_kitti")
    assert sorted(kitti.ids.tolist()) == sorted(SEMANTIC_KITTI_TABLE)
    assert kitti.unlabelled_id == 0 and kitti.ignore_index is None
    assert kitti.classes[kitti.ids.tolist().index(255)] == "moving_motorcyclist"
    rellis = load_ontology("rellis_lidar")
    assert sorted(rellis.ids.tolist()) == sorted(RELLIS_LIDAR_TABLE)
    assert rellis.unlabelled_id == 0 and rellis.classes[0] == "void"
    # The LiDAR ontology's names and colours are the image ontology's, id by id.
    image = load_ontology("rellis")
    for k, raw in enumerate(rellis.ids.tolist()):
        j = image.ids.tolist().index(raw)
        assert image.classes[j] == rellis.classes[k], raw
        assert image.colors[j].tolist() == rellis.colors[k].tolist(), raw


def test_learning_maps_give_the_benchmarks_learning_ids():
    """The 19 SemanticKITTI classes (ids 1..19) and RELLIS-3D's 14, learning id 0 ignored.

    The SemanticKITTI map is checked against semantic-kitti-api's own remapping in
    test_convert_log_kitti.py; RELLIS-3D's against its config, written out above.
    """
    kitti = load_ontology("semantic_kitti_learning")
    assert kitti.ids.tolist() == list(range(1, 20)) and kitti.unlabelled_id == 0
    remap = load_remap("rellis_lidar_learning")
    raw = np.array(sorted(RELLIS_LIDAR_LEARNING), dtype=np.uint16)
    index = remap.apply(raw)
    ids = np.where(index == X, 0, remap.target.ids[np.minimum(index, len(remap.target) - 1)])
    assert dict(zip(raw.tolist(), ids.tolist(), strict=True)) == RELLIS_LIDAR_LEARNING


def test_point_label_ids_are_16_bit_and_255_is_a_class_where_no_ignore_index(tmp_path):
    """Raw ids 0..65535; 255 refused only where ``ignore_index: 255`` says it is unlabelled.

    The ``unlabelled_id`` is unlabelled through every remap and may be in no other row.
    """
    from fewshot_seg.core.ontology import ontology_from_dict

    wide = ontology_from_dict({"classes": [{"id": 65535, "name": "a"}, {"id": 255, "name": "b"}]})
    assert wide.ids.tolist() == [65535, 255] and wide.unlabelled_values() == []
    with pytest.raises(FewshotError, match=r"classes\[0\].id: id must be an integer 0..65535"):
        ontology_from_dict({"classes": [{"id": 65536, "name": "a"}]}, "o.yaml")
    with pytest.raises(FewshotError, match=r"classes\[1\].id: 255 is the ontology's ignore_index"):
        ontology_from_dict(
            {"ignore_index": 255, "classes": [{"id": 1, "name": "a"}, {"id": 255, "name": "b"}]}
        )
    (tmp_path / "pts.yaml").write_text(
        "name: pts\nunlabelled_id: 0\nclasses: [{id: 0, name: none}, {id: 300, name: rock}]\n"
    )
    mapping = {"source": str(tmp_path / "pts.yaml"), "target": "offroad6"}
    remap = remap_from_dict({**mapping, "mapping": {"obstacle": ["rock"]}}, "r.yaml")
    np.testing.assert_array_equal(remap.apply(np.array([0, 300, 0], np.uint16)), [X, OB, X])
    with pytest.raises(FewshotError, match="pts's unlabelled id: it can only be ignored"):
        remap_from_dict({**mapping, "mapping": {"ground": ["none"]}}, "r.yaml")
    # The unlabelled id need not be a class's: it is unlabelled all the same.
    (tmp_path / "pts.yaml").write_text("unlabelled_id: 9\nclasses: [{id: 300, name: rock}]\n")
    remap = remap_from_dict({**mapping, "mapping": {"obstacle": ["rock"]}}, "r.yaml")
    np.testing.assert_array_equal(remap.apply(np.array([9, 300], np.uint16)), [X, OB])
    with pytest.raises(FewshotError, match="in no row of remap r: 0"):
        remap.apply(np.array([0], np.uint16))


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


def test_class_index_by_name_and_the_index_of_a_class_an_ontology_may_lack():
    """One lookup by name (core.classes): an error for a missing class, or -1 when asked."""
    from fewshot_seg.core.classes import class_index, class_index_or_absent

    ontology = load_ontology("offroad6")
    water = ontology.classes.index("water")
    assert class_index(ontology, "Water") == class_index_or_absent("offroad6", "water") == water
    assert class_index_or_absent(ontology, "lava") == -1
    with pytest.raises(FewshotError, match="lava"):
        class_index(ontology, "lava")
