"""Pre-annotations (`fewshot_seg.select.preannotate`).

Class map -> polygons -> CVAT / LabelMe files -> the project's own readers and `fewshot ingest`
-> the class map again. Polygons are rasterised for comparison by pycocotools (``paint``).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pycocotools.mask as coco_mask
import pytest
import torch

from fewshot_seg.core.ontology import IGNORE_INDEX, load_ontology, load_remap
from fewshot_seg.evaluate.predict import class_map
from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import read_label, write_rgb
from fewshot_seg.select.preannotate import confident_polygons
from label_tools import load_class_map, read_cvat_xml, read_labelme
from label_tools.labelme import render_labelme
from label_tools.names import IGNORE_NAME as IGNORE_LABEL
from label_tools.writers import (
    PreannotatedImage,
    cvat_labels,
    labelme_document,
    write_cvat_xml,
    write_labelme_json,
)

OFFROAD6 = load_ontology("offroad6")
CLASSES = load_class_map(OFFROAD6)
GROUND, GRASS, VEGETATION, OBSTACLE, WATER, SKY = range(6)
# pycocotools 2.0.x trips numpy 2's legacy __array__ check on every decode; values are fine.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def paint(polygons, height: int, width: int) -> np.ndarray:
    """Rasterise polygons as CVAT does, by ascending z_order, later wins.

    Each polygon through pycocotools' own frPyObjects + decode, not `label_tools.raster`.
    """
    canvas = np.full((height, width), IGNORE_INDEX, np.uint8)
    for p in sorted(polygons, key=lambda p: p.z_order):
        rles = coco_mask.frPyObjects([p.points.astype(np.float64).ravel().tolist()], height, width)
        canvas[coco_mask.decode(coco_mask.merge(rles)).astype(bool)] = p.class_index
    return canvas


def blob_map(seed: int, height: int = 90, width: int = 120) -> np.ndarray:
    """A class map of random overlapping ellipses and polygons, with unassigned bands and specks.

    The shapes are drawn over each other, so regions nest, touch diagonally and have holes.
    """
    rng = np.random.default_rng(seed)
    out = np.full((height, width), rng.integers(0, 6), np.uint8)
    for _ in range(25):
        value = int(rng.choice([*range(6), IGNORE_INDEX]))
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        axes = (int(rng.integers(1, 30)), int(rng.integers(1, 20)))
        if rng.random() < 0.7:
            cv2.ellipse(out, centre, axes, float(rng.uniform(0, 180)), 0, 360, value, -1)
        else:
            pts = rng.integers(0, [width, height], size=(6, 2)).astype(np.int32)
            cv2.fillPoly(out, [pts], value)
    speck = rng.random((height, width)) < 0.01
    out[speck] = rng.integers(0, 6, size=int(speck.sum()))
    return out


def agreement(pred: np.ndarray, back: np.ndarray, min_pixels: int = 2000) -> dict:
    """Agreement of a round trip with the class map it came from."""
    covered = back != IGNORE_INDEX
    confident = pred != IGNORE_INDEX
    ious = {}
    for c in range(OFFROAD6.num_classes):
        a, b = pred == c, back == c
        if a.sum() >= min_pixels:
            ious[OFFROAD6.classes[c]] = float((a & b).sum() / (a | b).sum())
    return {
        "agree_covered": float((back[covered] == pred[covered]).mean()) if covered.any() else 1.0,
        "confident_recovered": float(((back == pred) & confident).sum() / confident.sum()),
        "unassigned_labelled": float((pred[covered] == IGNORE_INDEX).mean()),
        "iou": ious,
    }


@pytest.mark.parametrize("seed", range(8))
def test_exact_outlines_give_back_the_map_pixel_for_pixel(seed):
    classes = blob_map(seed)
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=0, min_area_px=0)
    np.testing.assert_array_equal(paint(polygons, *classes.shape), classes)
    for p in polygons:
        assert p.points.dtype == np.float32 and p.points.shape[1] == 2 and len(p.points) >= 3
        # Quarter-pixel grid: no vertex on a pixel edge or centre (module docstring).
        assert np.allclose(np.modf(p.points)[0] % 0.5, 0.25)
    # LabelMe's rasterisation (PIL, as labelme's own) gives it back exactly as well.
    document = labelme_document(
        "a.png",
        width=classes.shape[1],
        height=classes.shape[0],
        polygons=polygons,
        ontology=OFFROAD6,
    )
    _, back = render_labelme(document, CLASSES, stroke_width=5.0, path="a.json")
    np.testing.assert_array_equal(back, classes)
    # The same map without the `ignore` polygons: unassigned holes take the container's
    # class, nothing else changes.
    filled = paint(
        confident_polygons(classes, num_classes=6, epsilon_px=0, min_area_px=0, unsure_holes=False),
        *classes.shape,
    )
    changed = filled != classes
    assert (classes[changed] == IGNORE_INDEX).all()


def test_nested_regions_come_back_with_rising_z_order():
    # Grass, a rock in it with an unsure ring around it, water inside the rock, and a patch
    # of ground inside the water.
    classes = np.full((100, 100), GRASS, np.uint8)
    cv2.circle(classes, (50, 50), 40, IGNORE_INDEX, -1)
    cv2.circle(classes, (50, 50), 34, OBSTACLE, -1)
    cv2.circle(classes, (50, 50), 20, WATER, -1)
    cv2.rectangle(classes, (45, 45), (54, 54), GROUND, -1)
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=0.5, min_area_px=20)
    assert [(p.class_index, p.z_order) for p in polygons] == [
        (GRASS, 0),
        (IGNORE_INDEX, 1),
        (OBSTACLE, 2),
        (WATER, 3),
        (GROUND, 4),
    ]
    assert polygons[-1].area_px == 100  # the 10x10 ground patch, counted in pixels
    back = paint(polygons, 100, 100)
    assert (back == classes).mean() > 0.99
    # Without `ignore` polygons the ring becomes grass, and only the ring changes (exact
    # outlines, so that simplification does not blur what changed).
    filled = paint(
        confident_polygons(
            classes, num_classes=6, epsilon_px=0, min_area_px=20, unsure_holes=False
        ),
        100,
        100,
    )
    ring = classes == IGNORE_INDEX
    assert (filled[ring] == GRASS).all()
    np.testing.assert_array_equal(filled[~ring], classes[~ring])


def test_small_regions_dropped_and_area_in_pixels():
    classes = np.full((60, 80), IGNORE_INDEX, np.uint8)
    classes[10:30, 10:30] = OBSTACLE  # 400 px
    classes[40:45, 50:55] = WATER  # 25 px: dropped
    classes[5:12, 60:67] = SKY  # 49 px: dropped at 50, kept at 49
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=1.0, min_area_px=50)
    assert [(p.class_index, p.area_px) for p in polygons] == [(OBSTACLE, 400)]
    kept = confident_polygons(classes, num_classes=6, epsilon_px=1.0, min_area_px=49)
    assert sorted(p.class_index for p in kept) == [OBSTACLE, SKY]
    # A square's simplified outline is its 4 corners, a quarter pixel inside its edges.
    square = polygons[0].points
    assert len(square) == 4
    np.testing.assert_allclose(square.min(0), [10.25, 10.25])
    np.testing.assert_allclose(square.max(0), [29.75, 29.75])


def test_bad_class_maps_are_refused():
    with pytest.raises(ValueError, match="values >= 6"):
        confident_polygons(np.full((4, 4), 7, np.uint8), num_classes=6)
    with pytest.raises(ValueError, match="uint8"):
        confident_polygons(np.zeros((4, 4), np.int64), num_classes=6)


def synthetic_views(count: int = 2) -> list[tuple[np.ndarray, np.ndarray]]:
    """(RGB, class map at the 0.5 rule) of synthetic forest views through the simulated segmenter.

    A model's prediction with its unsure boundaries and confusions.
    """
    from fewshot_seg.synth.biomes import get_biome
    from fewshot_seg.synth.camera import PinholeCamera, render
    from fewshot_seg.synth.dataset import random_view
    from fewshot_seg.synth.generate import generate_world
    from fewshot_seg.synth.noise import stream
    from fewshot_seg.synth.segmenter_sim import ours10_to_offroad6, simulate_semantics

    world = generate_world(get_biome("forest"), seed=3)
    camera = PinholeCamera.from_fov(320, 240, 90.0)
    views = []
    for i in range(count):
        rng = stream(0, "test_preannotate", i)
        view = render(world, camera, random_view(world, rng), rng=rng)
        probs = simulate_semantics(ours10_to_offroad6(view.label), view.distance, rng=rng)
        views.append((view.rgb, class_map(torch.from_numpy(probs.astype(np.float32)), 0.5)))
    return views


def test_round_trip_through_fewshot_ingest_cvat_and_labelme(tmp_path, cli):
    eps, min_area = 1.0, 64
    views = synthetic_views()
    images_dir, labelme_dir = tmp_path / "images", tmp_path / "labelme"
    images_dir.mkdir()
    entries = []
    for i, (rgb, classes) in enumerate(views):
        assert 0.01 < (classes == IGNORE_INDEX).mean() < 0.5  # a realistic unsure share
        name = f"view_{i}.png"
        write_rgb(images_dir / name, rgb)
        polygons = confident_polygons(classes, num_classes=6, epsilon_px=eps, min_area_px=min_area)
        entries.append(PreannotatedImage(name, classes.shape[1], classes.shape[0], polygons))
        height, width = classes.shape
        json_path = labelme_dir / f"view_{i}.json"
        write_labelme_json(
            json_path,
            f"../images/{name}",
            width=width,
            height=height,
            polygons=polygons,
            ontology=OFFROAD6,
        )
    write_cvat_xml(tmp_path / "annotations.xml", entries, OFFROAD6)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporary sibling
    for fmt, export in (("cvat-xml", tmp_path / "annotations.xml"), ("labelme", labelme_dir)):
        dst = tmp_path / f"ingested-{fmt}"
        result = cli("ingest", fmt, export, dst, "--images", images_dir, "--ontology", "offroad6")
        assert result.code == 0, result.stderr
        dataset = read_dataset(dst)
        labels = {s.id: dataset.read_label(s) for s in dataset.samples()}
        assert sorted(labels) == ["view_0", "view_1"]
        for i, (_, classes) in enumerate(views):
            back = labels[f"view_{i}"]
            measured = agreement(classes, back)
            print(fmt, f"view_{i}", f"epsilon_px={eps} min_area_px={min_area}", measured)
            assert measured["agree_covered"] >= 0.98
            assert measured["confident_recovered"] >= 0.95
            assert measured["unassigned_labelled"] <= 0.01
            assert measured["iou"] and min(measured["iou"].values()) >= 0.85
            # Both formats paint the same pixels but for vertices' sub-pixel rounding.
            if fmt == "labelme":
                cvat = read_dataset(tmp_path / "ingested-cvat-xml")
                assert (cvat.read_label(cvat.samples()[i]) == back).mean() > 0.98


def test_simplification_trades_points_for_agreement():
    (_, classes), *_ = synthetic_views(1)
    previous_points, previous_agree = None, None
    for eps in (0.0, 1.0, 2.0, 4.0):
        polygons = confident_polygons(classes, num_classes=6, epsilon_px=eps, min_area_px=0)
        points = sum(len(p.points) for p in polygons)
        agree = agreement(classes, paint(polygons, *classes.shape))["agree_covered"]
        print(f"epsilon_px={eps}: {len(polygons)} polygons, {points} points, agree {agree:.4f}")
        if previous_points is not None:
            assert points < previous_points
            assert agree <= previous_agree + 1e-3
        else:
            assert agree == 1.0  # exact outlines
        previous_points, previous_agree = points, agree


def test_hole_cost_without_ignore_polygons_is_measured_and_small():
    for _, classes in synthetic_views():
        exact = paint(
            confident_polygons(classes, num_classes=6, epsilon_px=0, min_area_px=0), *classes.shape
        )
        filled = paint(
            confident_polygons(
                classes, num_classes=6, epsilon_px=0, min_area_px=0, unsure_holes=False
            ),
            *classes.shape,
        )
        np.testing.assert_array_equal(exact, classes)
        cost = agreement(classes, filled)["unassigned_labelled"]
        print(f"unassigned holes filled by their container: {cost:.4f} of the covered pixels")
        assert 0 < cost < 0.02


def test_real_ycor_labels_round_trip_through_the_cvat_reader(tmp_path, ycor_root):
    remap = load_remap("yamaha")
    images = []
    maps = {}
    for folder in sorted((ycor_root / "train").iterdir())[:3]:
        classes = remap.apply(read_label(folder / "labels.png", remap.source))
        name = f"{folder.name}.jpg"
        maps[name] = classes
        polygons = confident_polygons(classes, num_classes=6, epsilon_px=1.0, min_area_px=64)
        images.append(PreannotatedImage(name, classes.shape[1], classes.shape[0], polygons))
        exact = confident_polygons(classes, num_classes=6, epsilon_px=0, min_area_px=0)
        np.testing.assert_array_equal(paint(exact, *classes.shape), classes)
    write_cvat_xml(tmp_path / "annotations.xml", images, OFFROAD6)
    read = dict(read_cvat_xml(tmp_path / "annotations.xml", CLASSES))
    assert sorted(read) == sorted(maps)
    for name, classes in maps.items():
        measured = agreement(classes, read[name])
        print("ycor", name, "epsilon_px=1.0 min_area_px=64", measured)
        assert measured["agree_covered"] >= 0.97
        assert measured["confident_recovered"] >= 0.95
        assert min(measured["iou"].values()) >= 0.85


def test_cvat_xml_carries_the_ontology_labels_and_polygon_attributes(tmp_path):
    classes = blob_map(2)  # has an unassigned hole
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=1.0, min_area_px=20)
    image = PreannotatedImage("a.jpg", classes.shape[1], classes.shape[0], polygons)
    write_cvat_xml(tmp_path / "annotations.xml", [image], OFFROAD6)
    root = ET.parse(tmp_path / "annotations.xml").getroot()
    assert root.tag == "annotations" and root.findtext("version") == "1.1"
    labels = root.findall("./meta/task/labels/label")
    names = [label.findtext("name") for label in labels]
    assert names[: OFFROAD6.num_classes] == list(OFFROAD6.classes)
    assert set(names[OFFROAD6.num_classes :]) <= {IGNORE_LABEL}
    for label, color in zip(labels, OFFROAD6.colors, strict=False):
        assert label.findtext("color") == "#" + bytes(color.tolist()).hex()
    # The same labels as the task's label constructor takes them (with `ignore`: used here).
    assert any(p.class_index == IGNORE_INDEX for p in polygons)
    assert [(e["name"], e["color"]) for e in cvat_labels(OFFROAD6)] == [
        (label.findtext("name"), label.findtext("color")) for label in labels
    ]
    (element,) = root.findall("image")
    assert element.attrib == {"id": "0", "name": "a.jpg", "width": "120", "height": "90"}
    shapes = element.findall("polygon")
    assert len(shapes) == len(polygons)
    z = [int(s.get("z_order")) for s in shapes]
    assert z == sorted(z)
    for shape, polygon in zip(shapes, polygons, strict=True):
        assert shape.get("source") == "auto" and shape.get("occluded") == "0"
        expected = IGNORE_LABEL if polygon.class_index == IGNORE_INDEX else None
        assert shape.get("label") == (expected or OFFROAD6.classes[polygon.class_index])
        xy = np.array([p.split(",") for p in shape.get("points").split(";")], float)
        np.testing.assert_allclose(xy, polygon.points)
    # The CVAT reader paints them as the direct rasterisation does.
    (name, back), *_ = read_cvat_xml(tmp_path / "annotations.xml", CLASSES)
    np.testing.assert_array_equal(back, paint(polygons, *classes.shape))


def test_labelme_json_has_labelme_5_keys(tmp_path):
    classes = blob_map(2)
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=1.0, min_area_px=20)
    path = tmp_path / "json" / "b.json"
    write_labelme_json(
        path,
        "../img/b.png",
        width=classes.shape[1],
        height=classes.shape[0],
        polygons=polygons,
        ontology=OFFROAD6,
    )
    document = json.loads(path.read_text())
    assert set(document) == {
        "version", "flags", "shapes", "imagePath", "imageData", "imageHeight", "imageWidth",
    }  # fmt: skip
    assert document["version"].startswith("5.") and document["imageData"] is None
    assert (document["imageHeight"], document["imageWidth"]) == classes.shape
    assert document["imagePath"] == "../img/b.png"
    for shape in document["shapes"]:
        assert set(shape) == {"label", "points", "group_id", "description", "shape_type", "flags"}
        assert shape["shape_type"] == "polygon"
        assert shape["label"] in (*OFFROAD6.classes, IGNORE_LABEL)
    (name, back), *_ = read_labelme(path, CLASSES)
    assert name == "../img/b.png"
    # labelme's PIL fill also paints the pixels its outline touches: on simplified slanted
    # edges of this map's many small regions that moves ~2% of the pixels (exact outlines:
    # none, tested above).
    assert (back == paint(polygons, *classes.shape)).mean() > 0.96


def test_all_unassigned_map_gives_no_shapes_and_valid_files(tmp_path):
    classes = np.full((30, 40), IGNORE_INDEX, np.uint8)
    assert confident_polygons(classes, num_classes=6) == []
    write_cvat_xml(tmp_path / "annotations.xml", [PreannotatedImage("c.png", 40, 30, [])], OFFROAD6)
    write_labelme_json(
        tmp_path / "c.json", "c.png", width=40, height=30, polygons=[], ontology=OFFROAD6
    )
    for name, label in (
        *read_cvat_xml(tmp_path / "annotations.xml", CLASSES),
        *read_labelme(tmp_path / "c.json", CLASSES),
    ):
        assert name == "c.png" and label.shape == (30, 40) and (label == IGNORE_INDEX).all()
    root = ET.parse(tmp_path / "annotations.xml").getroot()
    names = [label.findtext("name") for label in root.findall("./meta/task/labels/label")]
    assert names == list(OFFROAD6.classes)  # no `ignore` label when nothing uses it
