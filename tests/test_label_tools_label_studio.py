"""Label Studio JSON export: brush RLE and percent polygons."""

from __future__ import annotations

import json

import numpy as np
import pytest
from skimage.measure import points_in_poly

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, read_label_studio
from label_tools.label_studio import decode_brush_rle

H, W = 30, 40
CLASSES = load_class_map(load_ontology("offroad6"))


def encode_brush_rle(values: np.ndarray) -> list[int]:
    """Label Studio's brush encoder, written after label_studio_converter.brush.encode_rle.

    Word size 8, run size classes 3, 4, 8, 16 bits; single values as 1-long literal blocks.
    """
    values = np.asarray(values, dtype=np.uint8)
    bits = [f"{values.size:032b}", f"{8 - 1:05b}", "".join(f"{s - 1:04b}" for s in (3, 4, 8, 16))]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(values)) + 1])
    lengths = np.diff(np.concatenate([starts, [values.size]]))
    for start, length in zip(starts, lengths, strict=True):
        value = f"{values[start]:08b}"
        while length > 0:
            chunk = min(length, 2**16)
            if chunk == 1:
                bits.append("0" + "00" + "000" + value)
            else:
                for index, size in enumerate((3, 4, 8, 16)):
                    if chunk <= 2**size:
                        bits.append("1" + f"{index:02b}" + f"{chunk - 1:0{size}b}" + value)
                        break
            length -= chunk
    stream = "".join(bits)
    stream += "0" * (-len(stream) % 8)
    return [int(stream[i : i + 8], 2) for i in range(0, len(stream), 8)]


def brush_mask(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mask = np.zeros((H, W), bool)
    mask[5:25, 8:30] = True
    mask[rng.random((H, W)) < 0.03] ^= True
    return mask


def rgba_values(mask: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[mask] = 255
    if alpha is not None:
        rgba[..., 3] = alpha
    return rgba.ravel()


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


def test_brush_rle_round_trip_and_alpha_threshold():
    mask = brush_mask(0)
    alpha = np.where(mask, 200, 100).astype(np.uint8)
    alpha[0, :5] = [127, 128, 129, 0, 255]
    values = rgba_values(mask, alpha)
    decoded = decode_brush_rle(encode_brush_rle(values), values.size)
    np.testing.assert_array_equal(decoded, values)


def test_brush_and_percent_polygon(tmp_path):
    mask = brush_mask(1)
    polygon = [[50.0, 10.0], [95.0, 10.0], [95.0, 90.0], [50.0, 90.0]]  # percent
    results = [
        result(
            "brushlabels", {"format": "rle", "rle": encode_brush_rle(rgba_values(mask))}, ["Grass"]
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
            result(
                "brushlabels", {"format": "rle", "rle": encode_brush_rle(np.zeros(8))}, ["grass"]
            ),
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
    mask = brush_mask(3)
    rle = {"format": "rle", "rle": encode_brush_rle(rgba_values(mask))}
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
