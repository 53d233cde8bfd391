"""The polygon writers of `label_tools.writers`, read back by the project's own readers.

The writers take any polygon with ``class_index``, ``points`` and ``z_order`` (not only
pre-annotations): hand-made polygons here, nested and with an ``ignore`` hole, must come
back from `read_cvat_xml` / `read_labelme` as the canvas the CVAT reader's rasteriser paints.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from fewshot_seg.core.classes import class_index
from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology
from label_tools import (
    PreannotatedImage,
    load_class_map,
    raster,
    read_cvat_xml,
    read_labelme,
    write_cvat_xml,
    write_labelme_json,
)

OFFROAD6 = load_ontology("offroad6")
GRASS = class_index(OFFROAD6, "grass")
OBSTACLE = class_index(OFFROAD6, "obstacle")
HEIGHT, WIDTH = 40, 60


@dataclass(frozen=True)
class Shape:
    """A polygon as any caller may hold it."""

    class_index: int
    points: np.ndarray
    z_order: int


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float32)


# Written out of drawing order on purpose: the writers sort by z_order.
SHAPES = [
    Shape(OBSTACLE, box(20, 10, 30, 20), 1),
    Shape(IGNORE_INDEX, box(40, 25, 50, 35), 1),
    Shape(GRASS, box(5, 5, 55, 38), 0),
]


def expected() -> np.ndarray:
    canvas = raster.blank_canvas(HEIGHT, WIDTH)
    for shape in sorted(SHAPES, key=lambda s: s.z_order):
        rle = raster.polygon_rle([shape.points], HEIGHT, WIDTH)
        raster.paint_rle(canvas, rle, shape.class_index)
    return canvas


def test_cvat_xml_round_trip(tmp_path):
    path = tmp_path / "annotations.xml"
    write_cvat_xml(path, [PreannotatedImage("a.png", WIDTH, HEIGHT, SHAPES)], OFFROAD6)
    labels = [e.findtext("name") for e in ET.parse(path).getroot().iter("label")]
    assert labels == [*OFFROAD6.classes, "ignore"]
    (name, mask), *rest = read_cvat_xml(path, load_class_map(OFFROAD6))
    assert name == "a.png" and rest == []
    np.testing.assert_array_equal(mask, expected())
    assert (mask == OBSTACLE).sum() == 100 and (mask[25:35, 40:50] == IGNORE_INDEX).all()


def test_labelme_json_round_trip(tmp_path):
    path = tmp_path / "a.json"
    write_labelme_json(path, "a.png", WIDTH, HEIGHT, SHAPES, OFFROAD6)
    document = json.loads(path.read_text())
    assert [s["label"] for s in document["shapes"]] == ["grass", "obstacle", "ignore"]
    (_, mask), *_ = read_labelme(path, load_class_map(OFFROAD6))
    # LabelMe's rasteriser (PIL, as labelme's own) also paints the pixels an outline
    # touches: for a box with corners at integers, its last column and row as well. Every
    # other pixel is the CVAT reader's.
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    far_edges = np.zeros((HEIGHT, WIDTH), bool)
    for shape in SHAPES:
        (x0, y0), (x1, y1) = shape.points.min(0), shape.points.max(0)
        inside = (cols >= x0) & (cols <= x1) & (rows >= y0) & (rows <= y1)
        far_edges |= inside & ((cols == x1) | (rows == y1))
    differ = mask != expected()
    assert differ.any() and not (differ & ~far_edges).any()
    assert (mask[12:19, 22:29] == OBSTACLE).all() and (mask[27:34, 42:49] == IGNORE_INDEX).all()
