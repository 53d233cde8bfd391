"""Label Studio JSON export: brush RLE and percent polygons."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from skimage.measure import points_in_poly

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, read_label_studio
from label_tools.label_studio import decode_brush_rle

H, W = 30, 40
CLASSES = load_class_map(load_ontology("offroad6"))


# Brush RLEs written by Label Studio's own encoders and decoded by its converter
# (label-studio-converter's encode_rle / decode_rle and @thi.ng/rle-pack's encode, the front
# end's): see fixtures/label_studio_brush/make_fixture.py. Nothing here encodes an RLE.
with np.load(Path(__file__).parent / "fixtures" / "label_studio_brush" / "brush.npz") as _npz:
    BRUSH = dict(_npz)
CASES = sorted({key.split(".")[0] for key in BRUSH if key != "versions"})
ENCODERS = ("lsc", "rle_pack")


def brush_rle(case: str, encoder: str = "lsc") -> list[int]:
    """The fixture's RLE of ``case`` as a JSON export holds it: a list of ints."""
    return BRUSH[f"{case}.{encoder}"].tolist()


def brush_rgba(case: str) -> np.ndarray:
    """label-studio-converter's decoding of ``case``: (H, W, 4) uint8 (or flat)."""
    return BRUSH[f"{case}.values"].reshape(BRUSH[f"{case}.shape"])


def task(results, image="/data/upload/3/8f2e1c3a-frame_0001.jpg", **extra):
    return {"id": 11, "data": {"image": image}, "annotations": [{"result": results}], **extra}


def result(kind, value, labels):
    key = kind
    return {
        "type": kind,
        "original_width": W,
        "original_height": H,
        "from_name": "tag",
        "to_name": "image",
        "value": {**value, key: labels},
    }


def write(tmp_path, tasks):
    path = tmp_path / "export.json"
    path.write_text(json.dumps(tasks))
    return path


@pytest.mark.parametrize("encoder", ENCODERS)
@pytest.mark.parametrize("case", CASES)
def test_brush_rle_decodes_as_label_studios_converter(case, encoder):
    # Runs past 2**16, one value throughout, literal blocks of one value (the converter's
    # encoder) and of hundreds (rle-pack's), the stream's zero padding: all as decode_rle.
    expected = BRUSH[f"{case}.values"]
    decoded = decode_brush_rle(brush_rle(case, encoder), expected.size)
    assert decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, expected)


@pytest.mark.parametrize("encoder", ENCODERS)
@pytest.mark.parametrize("case", [c for c in CASES if BRUSH[f"{c}.shape"].size == 3])
def test_brush_export_gives_the_converters_alpha_thresholded(tmp_path, case, encoder):
    rgba = brush_rgba(case)
    height, width = rgba.shape[:2]
    res = {
        **result("brushlabels", {"format": "rle", "rle": brush_rle(case, encoder)}, ["Grass"]),
        "original_width": width,
        "original_height": height,
    }
    [(_, label)] = list(read_label_studio(write(tmp_path, [task([res])]), CLASSES))
    # Labelled where the converter's decoded alpha is at least BRUSH_ALPHA (128).
    np.testing.assert_array_equal(label, np.where(rgba[..., 3] >= 128, 1, 255))
    if case == "random_alpha":  # the row written around the threshold: 127, 128, 129, 0, 255
        np.testing.assert_array_equal(rgba[0, :5, 3], [127, 128, 129, 0, 255])
        np.testing.assert_array_equal(label[0, :5], [255, 1, 1, 255, 1])


def test_brush_and_percent_polygon(tmp_path):
    mask = brush_rgba("brush_1")[..., 3] == 255
    assert mask.shape == (H, W) and 0 < mask.sum() < H * W
    polygon = [[50.0, 10.0], [95.0, 10.0], [95.0, 90.0], [50.0, 90.0]]  # percent
    results = [
        result(
            "brushlabels", {"format": "rle", "rle": brush_rle("brush_1", "rle_pack")}, ["Grass"]
        ),
        result("polygonlabels", {"points": polygon, "closed": True}, ["water"]),
        {"type": "choices", "value": {"choices": ["sunny"]}},
    ]
    [(name, label)] = list(read_label_studio(write(tmp_path, [task(results)]), CLASSES))
    assert name == "data/upload/3/8f2e1c3a-frame_0001.jpg"
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    inside = points_in_poly(
        np.stack([xx.ravel(), yy.ravel()], 1), np.array(polygon) / 100 * [W, H]
    ).reshape(H, W)
    expected = np.full((H, W), 255, np.uint8)
    expected[mask] = 1
    expected[inside] = 4
    np.testing.assert_array_equal(label, expected)


def test_latest_uncancelled_annotation_and_local_files(tmp_path):
    box = {"x": 0, "y": 0, "width": 50, "height": 50, "rotation": 0}
    tasks = [
        {
            "id": 1,
            "data": {"image": "/data/local-files/?d=photos/b.png"},
            "annotations": [
                {"result": [result("rectanglelabels", box, ["sky"])]},
                {"result": [result("rectanglelabels", box, ["ground"])]},
                {"was_cancelled": True, "result": [result("rectanglelabels", box, ["water"])]},
            ],
        },
        {"id": 2, "data": {"image": "c.png"}, "annotations": []},
    ]
    [(name, label)] = list(read_label_studio(write(tmp_path, tasks), CLASSES))
    assert name == "photos/b.png"
    assert (label[:15, :20] == 0).all() and (label[15:] == 255).all()


@pytest.mark.parametrize(
    ("res", "fragment"),
    [
        (result("brushlabels", {"format": "rle", "rle": [1, 2, 3]}, ["grass"]), "truncated"),
        (
            result("brushlabels", {"format": "rle", "rle": brush_rle("zeros_8")}, ["grass"]),
            "holds 8 values",
        ),
        (result("polygonlabels", {"points": [[1, 1]]}, ["lava"]), "'lava'"),
        (
            {"type": "polygonlabels", "value": {"points": [], "polygonlabels": ["sky"]}},
            "original_height",
        ),
    ],
)
def test_bad_results(tmp_path, res, fragment):
    with pytest.raises(FewshotError) as info:
        list(read_label_studio(write(tmp_path, [task([res])]), CLASSES))
    assert fragment in str(info.value) and "export.json" in str(info.value)


def test_malformed_json(tmp_path):
    path = tmp_path / "export.json"
    path.write_text("[{")
    with pytest.raises(FewshotError, match="malformed JSON"):
        list(read_label_studio(path, CLASSES))


def test_tool_region_joined_to_its_labels_by_id(tmp_path):
    # A <Brush> + <Labels> config: the brush result and the labels result share an id; a
    # task holding only such a region is labelled (it used to vanish).
    mask = brush_rgba("brush_3")[..., 3] == 255
    rle = {"format": "rle", "rle": brush_rle("brush_3")}
    size = {"original_width": W, "original_height": H}
    results = [
        {"id": "b1", "type": "brush", "from_name": "brush", **size, "value": rle},
        {
            "id": "b1",
            "type": "labels",
            "from_name": "label",
            **size,
            "value": {**rle, "labels": ["water"]},
        },
    ]
    [(_, label)] = list(read_label_studio(write(tmp_path, [task(results)]), CLASSES))
    np.testing.assert_array_equal(label, np.where(mask, 4, 255))


def test_list_image_item_index_out_of_range(tmp_path):
    box = {"x": 0, "y": 0, "width": 50, "height": 50, "rotation": 0}
    bad = {**result("rectanglelabels", box, ["sky"]), "item_index": 2}
    tasks = [task([bad], image=["a.png", "b.png"])]
    with pytest.raises(FewshotError, match="item_index 2 but the task has 2 images"):
        list(read_label_studio(write(tmp_path, tasks), CLASSES))
