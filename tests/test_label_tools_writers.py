"""The polygon writers of `label_tools.writers`, read back and compared with the peers' masks.

The writers take any polygon with ``class_index``, ``points`` and ``z_order`` (not only
pre-annotations). Hand-made polygons here (nested, an ``ignore`` hole, a z_order tie that
document order decides, two tilted ones on a quarter-pixel grid running past the border)
are written, read back by `read_cvat_xml` / `read_labelme`, and compared with masks the
peers rasterise, never with this project's `label_tools.raster`:

- CVAT: each polygon through pycocotools' ``frPyObjects`` + ``decode`` (what CVAT's mask
  export, datumaro, calls);
- LabelMe: each polygon through labelme's own ``labelme.utils.shape_to_mask``, stored in
  tests/fixtures/labelme_shapes/shapes.npz by its make_fixture.py (labelme 6.3.1 in a
  separate venv).

The test only composes the peers' per-polygon masks: ascending z_order, ties in the given
order, later wins, onto a 255 canvas.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pycocotools.mask as coco_mask
import pytest

from fewshot_seg.core.classes import class_index
from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology
from label_tools import (
    PreannotatedImage,
    load_class_map,
    read_cvat_xml,
    read_labelme,
    write_cvat_xml,
    write_labelme_json,
)

# pycocotools 2.0.x trips numpy 2's legacy __array__ check on every decode; values are fine.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

OFFROAD6 = load_ontology("offroad6")
GRASS = class_index(OFFROAD6, "grass")
OBSTACLE = class_index(OFFROAD6, "obstacle")
WATER = class_index(OFFROAD6, "water")
VEGETATION = class_index(OFFROAD6, "vegetation")
HEIGHT, WIDTH = 40, 60
FIXTURE = Path(__file__).parent / "fixtures" / "labelme_shapes" / "shapes.npz"


@dataclass(frozen=True)
class Shape:
    """A polygon as any caller may hold it."""

    class_index: int
    points: np.ndarray
    z_order: int


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float32)


def quad(*xy: float) -> np.ndarray:
    return np.array(xy, dtype=np.float32).reshape(4, 2)


# Written out of drawing order on purpose: the writers sort by z_order (stably, so water,
# listed after grass with the same z_order, is drawn over it). Fixture order: make_fixture.py.
SHAPES = [
    Shape(OBSTACLE, box(20, 10, 30, 20), 1),
    Shape(IGNORE_INDEX, box(40, 25, 50, 35), 1),
    Shape(GRASS, box(5, 5, 55, 38), 0),
    # Past the left and bottom borders; overlaps grass.
    Shape(WATER, quad(-4.5, 30.25, 12.75, 33.5, 9.25, 44.0, -2.0, 46.75), 0),
    # Past the top and right borders; over grass.
    Shape(VEGETATION, quad(44.25, -6.5, 67.75, 3.0, 61.5, 17.25, 47.0, 12.75), 2),
]


def coco_masks(shapes: list[Shape]) -> list[np.ndarray]:
    """Each polygon rasterised by pycocotools alone, (H, W) bool."""
    masks = []
    for shape in shapes:
        rles = coco_mask.frPyObjects(
            [shape.points.astype(np.float64).ravel().tolist()], HEIGHT, WIDTH
        )
        masks.append(coco_mask.decode(coco_mask.merge(rles)).astype(bool))
    return masks


def labelme_masks() -> list[np.ndarray]:
    """Each polygon rasterised by labelme's shape_to_mask (the committed fixture)."""
    fixture = np.load(FIXTURE)
    # The fixture was made for these polygons: a change here needs make_fixture.py rerun.
    np.testing.assert_array_equal(fixture["points"], np.stack([s.points for s in SHAPES]))
    return list(fixture["masks"])


def compose(shapes: list[Shape], masks: list[np.ndarray]) -> np.ndarray:
    """The class mask: per-polygon masks painted by ascending z_order, later wins."""
    canvas = np.full((HEIGHT, WIDTH), IGNORE_INDEX, dtype=np.uint8)
    for number in sorted(range(len(shapes)), key=lambda n: shapes[n].z_order):
        canvas[masks[number]] = shapes[number].class_index
    return canvas


def swapped_z_order(shapes: list[Shape]) -> list[Shape]:
    """Negative control: the drawing order reversed."""
    top = max(s.z_order for s in shapes)
    return [replace(s, z_order=top - s.z_order) for s in shapes]


def tie_reversed(shapes: list[Shape], masks: list[np.ndarray]):
    """Negative control: grass and water (z_order 0 both) in the other document order."""
    order = [0, 1, 3, 2, 4]
    return [shapes[n] for n in order], [masks[n] for n in order]


def shifted(masks: list[np.ndarray], number: int, dx: int, dy: int) -> list[np.ndarray]:
    """Negative control: polygon ``number`` moved by whole pixels (away from the border)."""
    out = list(masks)
    out[number] = np.roll(masks[number], (dy, dx), axis=(0, 1))
    return out


def read_cvat(tmp_path: Path) -> np.ndarray:
    path = tmp_path / "annotations.xml"
    write_cvat_xml(path, [PreannotatedImage("a.png", WIDTH, HEIGHT, SHAPES)], OFFROAD6)
    labels = [e.findtext("name") for e in ET.parse(path).getroot().iter("label")]
    assert labels == [*OFFROAD6.classes, "ignore"]
    (name, mask), *rest = read_cvat_xml(path, load_class_map(OFFROAD6))
    assert name == "a.png" and rest == []
    return mask


def read_written_labelme(tmp_path: Path) -> np.ndarray:
    path = tmp_path / "a.json"
    write_labelme_json(
        path, "a.png", width=WIDTH, height=HEIGHT, polygons=SHAPES, ontology=OFFROAD6
    )
    document = json.loads(path.read_text())
    names = ["grass", "water", "obstacle", "ignore", "vegetation"]
    assert [s["label"] for s in document["shapes"]] == names
    (_, mask), *_ = read_labelme(path, load_class_map(OFFROAD6))
    return mask


def test_cvat_xml_reads_back_as_pycocotools_paints_it(tmp_path):
    mask = read_cvat(tmp_path)
    masks = coco_masks(SHAPES)
    np.testing.assert_array_equal(mask, compose(SHAPES, masks))
    assert (mask == OBSTACLE).sum() == 100 and (mask[25:35, 40:50] == IGNORE_INDEX).all()
    # Negative controls: the comparison sees a one-pixel shift and a swapped drawing order.
    moved = SHAPES[:]
    moved[0] = replace(SHAPES[0], points=SHAPES[0].points + np.float32([1, 0]))
    assert (mask != compose(moved, coco_masks(moved))).sum() == 20
    assert (mask != compose(swapped_z_order(SHAPES), masks)).sum() == 276
    assert (mask != compose(*tie_reversed(SHAPES, masks))).sum() == 36


def test_labelme_json_reads_back_as_labelme_paints_it(tmp_path):
    mask = read_written_labelme(tmp_path)
    masks = labelme_masks()
    np.testing.assert_array_equal(mask, compose(SHAPES, masks))
    assert (mask[10:21, 20:31] == OBSTACLE).all() and (mask[25:36, 40:51] == IGNORE_INDEX).all()
    # Negative controls, as for CVAT.
    assert (mask != compose(SHAPES, shifted(masks, 0, 0, 1))).sum() == 22
    assert (mask != compose(swapped_z_order(SHAPES), masks)).sum() == 328
    assert (mask != compose(*tie_reversed(SHAPES, masks))).sum() == 47


def outline_pixels(points: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels whose closed unit square an edge of the polygon touches.

    Any other pixel is wholly inside or wholly outside the polygon, so every rasteriser must
    agree on it; a pixel an edge touches is one where conventions may differ.
    """
    band = np.zeros((HEIGHT, WIDTH), bool)
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    for a, b in zip(points, np.roll(points, -1, axis=0), strict=True):
        xy = a + t * (b - a)
        for ex in (-1e-6, 1e-6):
            for ey in (-1e-6, 1e-6):
                cols, rows = (
                    np.floor(xy[:, 0] + ex).astype(int),
                    np.floor(xy[:, 1] + ey).astype(int),
                )
                keep = (cols >= 0) & (cols < WIDTH) & (rows >= 0) & (rows < HEIGHT)
                band[rows[keep], cols[keep]] = True
    return band


def differ_off_outline(
    a: list[np.ndarray], b: list[np.ndarray], bands: list[np.ndarray]
) -> list[int]:
    """Per polygon, the pixels where masks ``a`` and ``b`` differ away from its outline."""
    return [int((x != y)[~band].sum()) for x, y, band in zip(a, b, bands, strict=True)]


def test_cvat_and_labelme_agree_but_on_outline_pixels(tmp_path):
    # The same polygons through the two tools: pycocotools fills the pixels whose centre is
    # inside (edges traced at 5x resolution); PIL's polygon(outline=1, fill=1) also paints
    # every pixel the outline runs through. So they may differ only on pixels an edge
    # touches, and away from the outline not at all.
    coco, labelme = coco_masks(SHAPES), labelme_masks()
    bands = [outline_pixels(s.points) for s in SHAPES]
    assert differ_off_outline(coco, labelme, bands) == [0] * len(SHAPES)
    # Which and how many: for the boxes with integer corners, exactly the far column and the
    # far row (x = x1, y = y1: 11 + 11 - 1 pixels, 51 + 34 - 1 for grass), PIL's side only.
    for number in range(3):
        (x0, y0), (x1, y1) = (
            SHAPES[number].points.min(0).astype(int),
            SHAPES[number].points.max(0).astype(int),
        )
        far = np.zeros((HEIGHT, WIDTH), bool)
        far[y0 : y1 + 1, x1] = far[y1, x0 : x1 + 1] = True
        np.testing.assert_array_equal(labelme[number] & ~coco[number], far)
        assert not (coco[number] & ~labelme[number]).any()
    # The tilted ones (pycocotools 2.0.x, Pillow 13): water 5 pixels PIL's only; vegetation
    # 3 PIL's only and 1 pycocotools' only, of 203 (its outline touches 31 in the image).
    assert [int((labelme[n] & ~coco[n]).sum()) for n in (3, 4)] == [5, 3]
    assert [int((coco[n] & ~labelme[n]).sum()) for n in (3, 4)] == [0, 1]
    # Read back through the project, the two class masks differ only there too.
    cvat, lm = read_cvat(tmp_path), read_written_labelme(tmp_path)
    assert not ((cvat != lm) & ~np.logical_or.reduce(bands)).any()
    assert (cvat != lm).sum() == 117
    # Negative control: a one-pixel shift leaves the outline band (here: column 31, row 21).
    assert differ_off_outline(coco, shifted(labelme, 0, 1, 1), bands)[0] == 21
