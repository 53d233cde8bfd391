"""`fewshot ingest` of exports built to each tool's documented structure.

The exports (tests/fixtures/labels/, made by make_fixtures.py with the tools' own code) are
compared with an independent rasterisation: pycocotools for polygons and RLE, an analytic
ellipse and disc.
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pycocotools.mask as mask_api
import pytest
from conftest import assert_one_line_error
from PIL import Image

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.dataset import read_dataset
from label_tools import ReadReport, load_class_map, read_label_studio

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

FIXTURES = Path(__file__).parent / "fixtures" / "labels"
OFFROAD6 = load_ontology("offroad6")
LABEL_MAP = {
    "Rock": "obstacle",
    "Tall Grass": "grass",
    "Puddle": "water",
    "Dirt": "ground",
    "bush": "vegetation",
}


def class_of(name: str) -> int:
    """The class an export name becomes through LABEL_MAP (names compared in lower case)."""
    mapped = {k.lower(): v for k, v in LABEL_MAP.items()}.get(name.lower(), name.lower())
    return OFFROAD6.classes.index(mapped)


@pytest.fixture
def label_map(tmp_path) -> Path:
    path = tmp_path / "map.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in LABEL_MAP.items()))
    return path


def coco_polygon(rings: list[list[float]], height: int, width: int) -> np.ndarray:
    """Pycocotools' own rasterisation of polygon rings (pixel coordinates): (H, W) bool."""
    rle = mask_api.merge(mask_api.frPyObjects(rings, height, width))
    return mask_api.decode(rle).astype(bool)


def rotated(corners: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    """Corners turned clockwise on screen (y down) by ``degrees`` about ``centre``."""
    t = np.deg2rad(degrees)
    d = corners - centre
    return centre + np.stack(
        [d[:, 0] * np.cos(t) - d[:, 1] * np.sin(t), d[:, 0] * np.sin(t) + d[:, 1] * np.cos(t)], 1
    )


def ellipse_level(cx, cy, rx, ry, degrees, height, width) -> np.ndarray:
    """(H, W) float: the ellipse's implicit function at pixel centres (< 1 inside)."""
    yy, xx = np.mgrid[0:height, 0:width] + 0.5
    t = np.deg2rad(degrees)
    dx, dy = xx - cx, yy - cy
    u = dx * np.cos(t) + dy * np.sin(t)  # the point turned back by the ellipse's rotation
    v = -dx * np.sin(t) + dy * np.cos(t)
    return (u / rx) ** 2 + (v / ry) ** 2


def ingest(cli, fmt, export, dst, images, *extra):
    return cli("ingest", fmt, export, dst, "--images", images, "--ontology", "offroad6", *extra)


# --- CVAT project export: three subsets sharing a file name ------------------------------


def cvat_expected(image: ET.Element, group_label: dict[str, str]) -> np.ndarray:
    """The fixture's shapes of one image painted by (z_order, document order).

    Each shape rasterised independently: polygons and boxes by pycocotools, <mask> RLE
    (row-major over its box) decoded by pycocotools as the column-major RLE of the transposed
    box.
    """
    height, width = int(image.get("height")), int(image.get("width"))
    canvas = np.full((height, width), 255, np.uint8)
    shapes = sorted(
        enumerate(c for c in image if c.tag != "tag"),
        key=lambda item: (int(item[1].get("z_order", 0)), item[0]),
    )
    for _, shape in shapes:
        label = group_label.get(shape.get("group_id", "0"), shape.get("label"))
        if shape.tag == "polygon":
            xy = [float(v) for p in shape.get("points").split(";") for v in p.split(",")]
            mask = coco_polygon([xy], height, width)
        elif shape.tag == "box":
            x0, y0, x1, y1 = (float(shape.get(k)) for k in ("xtl", "ytl", "xbr", "ybr"))
            corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
            corners = rotated(corners, corners.mean(0), float(shape.get("rotation", 0)))
            mask = coco_polygon([corners.ravel().tolist()], height, width)
        else:
            assert shape.tag == "mask"
            w, h, left, top = (int(shape.get(k)) for k in ("width", "height", "left", "top"))
            counts = [int(v) for v in shape.get("rle").split(",")]
            box = mask_api.decode(mask_api.frPyObjects({"size": [w, h], "counts": counts}, w, h))
            mask = np.zeros((height, width), bool)
            mask[top : top + h, left : left + w] = box.T.astype(bool)
        canvas[mask] = class_of(label)
    return canvas


def test_cvat_project_export_with_subsets_sharing_names(tmp_path, cli, label_map):
    root = FIXTURES / "cvat_project"
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    dst = tmp_path / "out"
    result = ingest(
        cli, "cvat-xml", root / "annotations.xml", dst, root / "images", "--label-map", label_map
    )
    assert result.code == 0, result.stderr
    # One summary line: images by split, shapes read per kind, nothing skipped.
    assert result.stdout.strip().splitlines() == [
        f"wrote {dst}: 4 images (test 1, train 2, val 1); "
        "read: box 1, mask 1, polygon 6, tag 1; skipped: none"
    ]
    data = read_dataset(dst)
    rows = data.manifest.set_index("id")["split"].to_dict()
    assert rows == {
        "Train__img0": "train",
        "Train__img1": "train",
        "Validation__img0": "val",
        "Test__img0": "test",
    }
    assert data.info.extra["ingest"]["subsets"] == {
        "Test": "test",
        "Train": "train",
        "Validation": "val",
    }
    xml = ET.parse(root / "annotations.xml").getroot()
    for image in xml.iter("image"):
        sample_id = f"{image.get('subset')}__{Path(image.get('name')).stem}"
        [sample] = [s for s in data.samples() if s.id == sample_id]
        # Each subset's own photo, though all three are called img0.jpg.
        source = root / "images" / image.get("subset") / image.get("name")
        assert sample.image.read_bytes() == source.read_bytes()
        # The group (a large "Tall Grass" and a small "Rock" part) takes its largest
        # member's label, as CVAT's mask export does.
        expected = cvat_expected(image, {"1": "Tall Grass"})
        np.testing.assert_array_equal(data.read_label(sample), expected, err_msg=sample_id)
    validation = data.read_label([s for s in data.samples() if s.id == "Validation__img0"][0])
    assert not (validation == class_of("Rock")).any() and (validation == 1).sum() > 600
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before


def datumaro_class_mask(folder: Path, stem: str) -> np.ndarray:
    """Datumaro's Segmentation mask export of one image -> (H, W) uint8 offroad6 classes.

    255 for its background (what CVAT's mask export calls unlabelled).
    """
    colours = {}
    for line in (folder / "labelmap.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, rgb = line.split(":")[:2]
            colours[tuple(int(v) for v in rgb.split(","))] = name
    rgb = np.asarray(Image.open(folder / "SegmentationClass" / f"{stem}.png").convert("RGB"))
    out = np.full(rgb.shape[:2], 255, np.uint8)
    for colour, name in colours.items():
        if name != "background":
            out[(rgb == colour).all(axis=2)] = class_of(name)
    return out


def test_cvat_project_agrees_with_datumaros_mask_export(tmp_path, cli, label_map):
    # datumaro (CVAT's export library) painted each image through CVAT's mask-export
    # pipeline: group leaders, z-order, rotated boxes and <mask> RLE as CVAT does them.
    root = FIXTURES / "cvat_project"
    dst = tmp_path / "out"
    result = ingest(
        cli, "cvat-xml", root / "annotations.xml", dst, root / "images", "--label-map", label_map
    )
    assert result.code == 0, result.stderr
    data = read_dataset(dst)
    for sample in data.samples():
        subset, stem = sample.id.split("__")
        theirs = datumaro_class_mask(root / "datumaro" / subset, stem)
        np.testing.assert_array_equal(data.read_label(sample), theirs, err_msg=sample.id)


def test_cvat_subsets_split_override_and_images_of_one_subset(tmp_path, cli, label_map):
    root = FIXTURES / "cvat_project"
    export = root / "annotations.xml"
    result = ingest(
        cli, "cvat-xml", export, tmp_path / "a", root / "images", "--label-map", label_map,
        "--split", "Validation=train", "--split", "Test=val",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    splits = read_dataset(tmp_path / "a").manifest.set_index("id")["split"].to_dict()
    assert splits["Validation__img0"] == "train" and splits["Test__img0"] == "val"
    result = ingest(
        cli, "cvat-xml", export, tmp_path / "b", root / "images", "--label-map", label_map,
        "--split", "test",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert set(read_dataset(tmp_path / "b").manifest["split"]) == {"test"}
    result = ingest(cli, "cvat-xml", export, tmp_path / "c", root / "images", "--split", "holdout")
    assert_one_line_error(result, "--split", "'holdout'")
    # Only one subset's folder: the other subsets' img0.jpg must not become that photo.
    flat = tmp_path / "flat"
    for subset, name in [("Train", "img0.jpg"), ("Train", "img1.jpg"), ("Validation", "img0.jpg")]:
        (flat / subset).mkdir(parents=True, exist_ok=True)
        shutil.copy(root / "images" / subset / name, flat / subset / name)
    test_only = tmp_path / "test_only"
    shutil.copytree(root / "images" / "Test", test_only)
    shutil.copy(root / "images" / "Train" / "img1.jpg", test_only / "img1.jpg")
    result = ingest(cli, "cvat-xml", export, tmp_path / "d", test_only, "--label-map", label_map)
    assert_one_line_error(result, "annotations.xml", "are both the image img0.jpg")
    assert not (tmp_path / "d").exists()


# --- Label Studio: <Labels> + tools, ellipselabels, list data.image, no original size -----


def ls_expected(task_results: list[dict], height: int, width: int):
    """(expected canvas, don't-care mask).

    Regions painted in order, polygons and rectangles by pycocotools, ellipses and keypoints
    analytically (pixels within half a pixel of their outline are don't-care), brushes from the
    alpha the converter decoded.
    """
    canvas = np.full((height, width), 255, np.uint8)
    unsure = np.zeros((height, width), bool)
    labels = {r["id"]: r["value"][r["type"]] for r in task_results if "labels" in r["type"]}
    sx, sy = width / 100, height / 100
    done = set()
    for result in task_results:
        kind, value = result["type"].removesuffix("labels"), result["value"]
        if result["id"] in done or kind in ("", "choices"):
            continue
        done.add(result["id"])
        band = np.zeros_like(unsure)
        if kind == "rectangle":
            x, y, w, h = value["x"] * sx, value["y"] * sy, value["width"] * sx, value["height"] * sy
            corners = rotated(
                np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]), np.array([x, y]),
                value["rotation"],
            )  # fmt: skip
            mask = coco_polygon([corners.ravel().tolist()], height, width)
        elif kind == "polygon":
            xy = (np.array(value["points"]) * [sx, sy]).ravel().tolist()
            mask = coco_polygon([xy], height, width)
        elif kind == "ellipse":
            rx, ry = value["radiusX"] * sx, value["radiusY"] * sy
            level = ellipse_level(
                value["x"] * sx, value["y"] * sy, rx, ry, value["rotation"], height, width
            )
            mask = level < 1
            slack = 1.0 / min(rx, ry)  # about half a pixel either side of the outline
            band = np.abs(np.sqrt(level) - 1) < slack
        elif kind == "keypoint":
            yy, xx = np.mgrid[0:height, 0:width] + 0.5
            dist = np.hypot(xx - value["x"] * sx, yy - value["y"] * sy)
            mask, band = dist < 2.5, np.abs(dist - 2.5) < 1.0  # a 5-px dot
        else:
            alpha = np.asarray(Image.open(FIXTURES / "label_studio" / f"brush_alpha_{kind}.png"))
            mask = alpha >= 128  # the documented threshold
        canvas[mask] = class_of(labels[result["id"]][0])
        # A later region decides the pixels it surely covers; its outline is unsure.
        unsure = (unsure & ~(mask & ~band)) | band
    return canvas, unsure


def test_label_studio_tool_regions_lists_and_sizes_from_files(tmp_path, cli, label_map):
    root = FIXTURES / "label_studio"
    dst = tmp_path / "out"
    result = ingest(cli, "label-studio", root / "export.json", dst, root, "--label-map", label_map)
    assert result.code == 0, result.stderr
    assert result.stdout.strip().splitlines() == [
        f"wrote {dst}: 4 images; read: brush 1, choices 1, ellipse 2, keypoint 1, magicwand 1, "
        "polygon 2, rectangle 3; skipped: none"
    ]
    data = read_dataset(dst)
    labels = {s.id: data.read_label(s) for s in data.samples()}
    assert sorted(labels) == [
        "images__drive_a",
        "images__drive_b",
        "images__drive_c",
        "images__old",
    ]
    tasks = json.loads((root / "export.json").read_text())
    a_results, b_results, old_results = (t["annotations"][0]["result"] for t in tasks)
    expected, unsure = ls_expected(a_results, 48, 64)
    got = labels["images__drive_a"]
    assert unsure.sum() < 0.1 * got.size
    np.testing.assert_array_equal(got[~unsure], expected[~unsure])
    # Every region left its mark: nothing dropped, brush and magic wand included.
    assert {int(v) for v in np.unique(got)} == {0, 1, 3, 4, 5, 255}
    assert (got[np.asarray(Image.open(root / "brush_alpha_brush.png")) >= 128] == 1).all()
    # data.image as a list: one image per entry, results by item_index.
    for item, sample_id in enumerate(["images__drive_b", "images__drive_c"]):
        mine = [r for r in b_results if r.get("item_index", 0) == item]
        np.testing.assert_array_equal(labels[sample_id], ls_expected(mine, 48, 64)[0])
    # No original_width / original_height: the size is the image file's.
    assert "original_width" not in old_results[0]
    np.testing.assert_array_equal(labels["images__old"], ls_expected(old_results, 48, 64)[0])


def test_label_studio_without_size_nor_image_file(tmp_path, label_map):
    tasks = json.loads((FIXTURES / "label_studio" / "export.json").read_text())
    path = tmp_path / "export.json"
    path.write_text(json.dumps(tasks[2:]))
    classes = load_class_map(OFFROAD6, label_map)
    with pytest.raises(FewshotError, match="original_width.*no image file found"):
        list(read_label_studio(path, classes, report=ReadReport()))
    [(name, label)] = list(read_label_studio(path, classes, image_size=lambda name: (4, 6)))
    assert name.endswith("old.png") and label.shape == (4, 6)


# --- COCO: every category listed, few used ------------------------------------------------


def test_coco_with_unused_categories_needs_only_used_ones_mapped(tmp_path, cli, label_map):
    root = FIXTURES / "coco"
    coco = json.loads((root / "annotations.json").read_text())
    used = {a["category_id"] for a in coco["annotations"]}
    assert len(coco["categories"]) == 21 and len(used) == 6
    names = {c["id"]: c["name"] for c in coco["categories"]}
    unused = {names[i].lower() for i in set(names) - used}
    assert not unused & {k.lower() for k in LABEL_MAP} and not unused & set(OFFROAD6.classes)
    dst = tmp_path / "out"
    result = ingest(cli, "coco", root / "annotations.json", dst, root, "--label-map", label_map)
    assert result.code == 0, result.stderr
    assert "2 images; read: polygon 5, rle 1; skipped: none" in result.stdout
    data = read_dataset(dst)
    for image in coco["images"]:
        expected = np.full((image["height"], image["width"]), 255, np.uint8)
        for annotation in (a for a in coco["annotations"] if a["image_id"] == image["id"]):
            segmentation = annotation["segmentation"]
            if isinstance(segmentation, list):
                rle = mask_api.merge(
                    mask_api.frPyObjects(segmentation, image["height"], image["width"])
                )
            else:
                rle = segmentation
            expected[mask_api.decode(rle).astype(bool)] = class_of(names[annotation["category_id"]])
        [sample] = [s for s in data.samples() if s.id == f"images__{Path(image['file_name']).stem}"]
        np.testing.assert_array_equal(data.read_label(sample), expected)


# --- Nothing lost silently: per reader, an unknown element fails, or is skipped and counted --


def _png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def unknown_export(fmt: str, folder: Path) -> tuple[Path, str]:
    """An export of ``fmt`` for the image a.png (8x6) with one element no reader understands.

    Beside that element it holds one known region (sky over the top two rows). Returns
    (export, the summary's skipped kind).
    """
    sky = [[0, 0], [8, 0], [8, 2], [0, 2]]
    if fmt == "cvat-xml":
        path = folder / "annotations.xml"
        path.write_text(
            '<annotations><version>1.1</version><image id="0" name="a.png" width="8" '
            'height="6"><polygon label="sky" points="0,0;8,0;8,2;0,2" z_order="0"/>'
            '<skeleton label="person" z_order="0"><points label="head" points="3,3"/>'
            "</skeleton></image></annotations>"
        )
        return path, "<skeleton> 1"
    if fmt == "cvat-mask":
        import zipfile

        rgb = np.zeros((6, 8, 3), np.uint8)
        rgb[:2] = [0, 0, 255]
        rgb[4:, :3] = [9, 9, 9]  # in no line of labelmap.txt
        _png(folder / "a_mask.png", rgb)
        path = folder / "masks.zip"
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr(
                "labelmap.txt",
                "# label:color_rgb:parts:actions\nbackground:0,0,0::\nsky:0,0,255::\n",
            )
            archive.write(folder / "a_mask.png", "SegmentationClass/a.png")
        return path, "colour not in labelmap.txt 1"
    if fmt == "coco":
        path = folder / "coco.json"
        coco = {
            "images": [{"id": 1, "file_name": "a.png", "width": 8, "height": 6}],
            "categories": [{"id": 1, "name": "sky"}],
            "annotations": [
                {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [sum(sky, [])]},
                {"id": 2, "image_id": 1, "category_id": 1, "keypoints": [3, 3, 2]},
            ],
        }
        path.write_text(json.dumps(coco))
        return path, "no geometry 1"
    if fmt == "labelme":
        path = folder / "a.json"
        shapes = [
            {"label": "sky", "points": [[0, 0], [7.9, 1.9]], "shape_type": "rectangle"},
            {"label": "grass", "points": [[1, 1], [2, 2]], "shape_type": "cuboid"},
        ]
        path.write_text(
            json.dumps({"shapes": shapes, "imagePath": "a.png", "imageHeight": 6, "imageWidth": 8})
        )
        return path, "cuboid 1"
    if fmt == "label-studio":
        path = folder / "export.json"
        size = {"original_width": 8, "original_height": 6}
        box = {"x": 0, "y": 0, "width": 100, "height": 100 / 3, "rotation": 0}
        results = [
            {
                "id": "r1",
                "type": "rectanglelabels",
                **size,
                "value": {**box, "rectanglelabels": ["sky"]},
            },
            {"id": "v1", "type": "videorectangle", **size, "value": {"sequence": []}},
        ]
        path.write_text(
            json.dumps(
                [{"id": 4, "data": {"image": "a.png"}, "annotations": [{"result": results}]}]
            )
        )
        return path, "type videorectangle 1"
    assert fmt == "masks"
    index = np.full((6, 8), 255, np.uint8)
    index[:2] = 5
    index[5, 0] = 77  # no class of offroad6, no table entry
    _png(folder / "masks" / "a.png", index)
    return folder / "masks", "index not a class 1"


@pytest.mark.parametrize(
    "fmt", ["cvat-xml", "cvat-mask", "coco", "labelme", "label-studio", "masks"]
)
def test_unknown_element_fails_or_is_skipped_and_counted(tmp_path, cli, fmt):
    images = tmp_path / "images"
    _png(images / "a.png", np.zeros((6, 8, 3), np.uint8))
    export, skipped = unknown_export(fmt, tmp_path)
    strict = ingest(cli, fmt, export, tmp_path / "strict", images)
    naming = {
        "cvat-xml": "image a.png: unknown element <skeleton>",
        "cvat-mask": "SegmentationClass/a.png: colour (9,9,9) not in labelmap.txt",
        "coco": "image a.png: annotation 2: annotation without segmentation or bbox",
        "labelme": "shape 1: unknown shape_type 'cuboid'",
        "label-studio": "task 4 (a.png): result v1: unknown result type 'videorectangle'",
        "masks": "a.png: index 77 is no class 0..5 nor 255",
    }[fmt]
    assert_one_line_error(strict, naming, "--skip-unknown")
    assert not (tmp_path / "strict").exists()
    dst = tmp_path / "skipped"
    result = ingest(cli, fmt, export, dst, images, "--skip-unknown")
    assert result.code == 0, result.stderr
    [line] = result.stdout.strip().splitlines()
    assert line.startswith(f"wrote {dst}: 1 images; read: ") and line.endswith(
        f"skipped: {skipped}"
    )
    data = read_dataset(dst)
    label = data.read_label(data.samples()[0])
    # The known region is kept; the skipped element painted nothing.
    expected = np.full((6, 8), 255, np.uint8)
    expected[:2] = 5
    np.testing.assert_array_equal(label, expected)


def test_label_studio_regions_without_label_or_geometry(tmp_path):
    size = {"original_width": 8, "original_height": 6}
    box = {"x": 0, "y": 0, "width": 50, "height": 50, "rotation": 0}
    results = [
        {"id": "a", "type": "rectangle", **size, "value": box},  # drawn, never labelled
        {"id": "b", "type": "labels", **size, "value": {"start": 0, "end": 4, "labels": ["sky"]}},
        {"id": "c", "type": "rectangle", **size, "value": box},
        {"id": "c", "type": "labels", **size, "value": {**box, "labels": ["water"]}},
    ]
    path = tmp_path / "export.json"
    path.write_text(
        json.dumps([{"id": 9, "data": {"image": "a.png"}, "annotations": [{"result": results}]}])
    )
    classes = load_class_map(OFFROAD6)
    with pytest.raises(FewshotError, match="result a: a rectangle region without a label"):
        list(read_label_studio(path, classes))
    report = ReadReport(skip_unknown=True)
    [(_, label)] = list(read_label_studio(path, classes, report=report))
    assert (label[:3, :4] == 4).all() and (label[3:] == 255).all()
    assert report.skipped == {"rectangle unlabelled": 1, "labels alone": 1}
    assert report.read == {"rectangle": 1}
