"""COCO JSON: polygons and RLE, decoded as pycocotools decodes them."""

from __future__ import annotations

import json

import numpy as np
import pycocotools.mask as mask_api
import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, raster, read_coco
from label_tools.coco import compressed_counts

# pycocotools 2.0.x trips numpy 2's legacy __array__ check on every decode; values are fine.
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

H, W = 40, 50
CLASSES = load_class_map(load_ontology("offroad6"))


def uncompressed_rle(mask: np.ndarray) -> list[int]:
    """Column-major alternating runs, zeros first (written here, not by pycocotools)."""
    flat = mask.ravel(order="F").astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    runs = np.diff(np.concatenate([[0], change, [flat.size]])).tolist()
    return [0, *runs] if flat[0] else runs


def export(tmp_path, annotations, categories=None, images=None):
    data = {
        "images": images or [{"id": 7, "file_name": "dir/a.png", "width": W, "height": H}],
        "categories": categories
        or [{"id": 1, "name": "Obstacle"}, {"id": 2, "name": "water"}, {"id": 3, "name": "sky"}],
        "annotations": annotations,
    }
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(data))
    return path


def blob(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mask = np.zeros((H, W), np.uint8)
    mask[rng.integers(0, H // 2) :][:, rng.integers(0, W // 2) : rng.integers(W // 2, W)] = 1
    mask[rng.random((H, W)) < 0.05] ^= 1  # scattered flips: many short runs
    return mask


def test_rle_compressed_and_uncompressed_equal_pycocotools(tmp_path):
    a, b = blob(1), blob(2)
    compressed = mask_api.encode(np.asfortranarray(b))
    annotations = [
        {
            "id": 1,
            "image_id": 7,
            "category_id": 1,
            "segmentation": {"size": [H, W], "counts": uncompressed_rle(a)},
        },
        {
            "id": 2,
            "image_id": 7,
            "category_id": 2,
            "segmentation": {"size": [H, W], "counts": compressed["counts"].decode("ascii")},
        },
    ]
    [(name, label)] = list(read_coco(export(tmp_path, annotations), CLASSES))
    assert name == "dir/a.png"
    ref_a = mask_api.decode(
        mask_api.frPyObjects({"size": [H, W], "counts": uncompressed_rle(a)}, H, W)
    )
    ref_b = mask_api.decode(compressed)
    np.testing.assert_array_equal(ref_a, a)  # our test encoder is right
    expected = np.full((H, W), 255, np.uint8)
    expected[ref_a.astype(bool)] = 3
    expected[ref_b.astype(bool)] = 4  # later annotation wins
    np.testing.assert_array_equal(label, expected)


def test_compressed_counts_match_pycocotools_encoder():
    rng = np.random.default_rng(4)
    for trial in range(60):
        h, w = (int(v) for v in rng.integers(1, 50, 2))
        mask = (rng.random((h, w)) < rng.random()).astype(np.uint8)
        if trial % 4 == 0:
            mask[:] = trial % 8 == 0
        counts = compressed_counts(mask_api.encode(np.asfortranarray(mask))["counts"])
        assert counts.tolist() == uncompressed_rle(mask)


def test_polygon_rings_union_and_four_number_ring(tmp_path):
    rings = [[2, 2, 12, 2, 12, 9, 2, 9], [30.5, 20.2, 48.7, 22.1, 40.2, 38.9]]
    annotations = [
        {"id": 1, "image_id": 7, "category_id": 3, "segmentation": rings},
        # Four numbers are a two-point polygon (covers nothing), not the box 5,5,10,10.
        {"id": 2, "image_id": 7, "category_id": 1, "segmentation": [[5, 5, 10, 10]]},
    ]
    [(_, label)] = list(read_coco(export(tmp_path, annotations), CLASSES))
    ref = mask_api.decode(mask_api.merge(mask_api.frPyObjects(rings, H, W))).astype(bool)
    expected = np.where(ref, 5, 255)
    np.testing.assert_array_equal(label, expected)
    assert (label[3:9, 2:12] == 5).all()
    assert not (label == 3).any()


def test_polygon_past_border_and_bbox_fallback(tmp_path):
    annotations = [
        {
            "id": 1,
            "image_id": 7,
            "category_id": 2,
            "segmentation": [[-10, -10, 20, -10, 20, 8, -10, 8]],
        },
        {"id": 2, "image_id": 7, "category_id": 1, "bbox": [40, 30, 20, 20]},
    ]
    [(_, label)] = list(read_coco(export(tmp_path, annotations), CLASSES))
    expected = np.full((H, W), 255, np.uint8)
    expected[:8, :20] = 4
    expected[30:, 40:] = 3
    np.testing.assert_array_equal(label, expected)


def test_image_without_annotations_is_unlabelled(tmp_path):
    images = [{"id": 1, "file_name": "b.jpg", "width": 5, "height": 4}]
    [(name, label)] = list(read_coco(export(tmp_path, [], images=images), CLASSES))
    assert name == "b.jpg" and (label == 255).all() and label.shape == (4, 5)


@pytest.mark.parametrize(
    ("annotation", "fragment"),
    [
        ({"category_id": 9, "segmentation": [[0, 0, 5, 0, 5, 5]]}, "unknown category_id 9"),
        ({"category_id": 1, "segmentation": {"size": [H, W], "counts": [3, 4]}}, "sum to 7"),
        ({"category_id": 1, "segmentation": {"size": [4, 4], "counts": "04"}}, "RLE size"),
        ({"category_id": 1, "segmentation": [[0, 0, 5, 0, 5]]}, "odd length"),
        ({"category_id": 1, "segmentation": {"size": [H, W], "counts": "~~"}}, "outside"),
        # Valid characters, wrong total: must be refused before pycocotools writes past
        # the end of its buffer.
        ({"category_id": 1, "segmentation": {"size": [H, W], "counts": "0Wo1"}}, "sum to"),
        ({"category_id": 1, "segmentation": {"size": [H, W], "counts": "0o"}}, "inside a number"),
    ],
)
def test_bad_annotations(tmp_path, annotation, fragment):
    path = export(tmp_path, [{"id": 3, "image_id": 7, **annotation}])
    with pytest.raises(FewshotError) as info:
        list(read_coco(path, CLASSES))
    assert fragment in str(info.value) and "coco.json" in str(info.value)


def test_unknown_category_name_when_used_and_malformed_json(tmp_path):
    categories = [
        {"id": 1, "name": "Dinosaur"},
        {"id": 2, "name": "Unicorn"},
        {"id": 3, "name": "sky"},
    ]
    used = [{"id": 1, "image_id": 7, "category_id": 3, "bbox": [0, 0, 4, 4]}]
    # Unused categories need no class (exporters list every category of a project) ...
    [(_, label)] = list(read_coco(export(tmp_path, used, categories=categories), CLASSES))
    assert (label[:4, :4] == 5).all()
    # ... a used one does.
    used.append({"id": 2, "image_id": 7, "category_id": 1, "bbox": [0, 0, 4, 4]})
    path = export(tmp_path, used, categories=categories)
    with pytest.raises(FewshotError, match="'Dinosaur' is no class of offroad6"):
        list(read_coco(path, CLASSES))
    path.write_text('{"images": [')
    with pytest.raises(FewshotError, match="malformed JSON"):
        list(read_coco(path, CLASSES))


@pytest.mark.parametrize("seed", range(6))
def test_paint_runs_equals_pycocotools_decode(seed):
    # Windowed painting of run lengths against pycocotools' decode of the whole image:
    # blobs, scattered pixels, the first and last pixel, whole columns, nothing at all.
    rng = np.random.default_rng(seed)
    mask = np.zeros((H, W), np.uint8)
    if seed == 1:
        mask[0, 0] = mask[-1, -1] = 1
    elif seed == 2:
        mask[:, 7:9] = 1
    elif seed > 2:
        mask = blob(seed)
        mask[rng.random((H, W)) < 0.01 * seed] = 1
    rle = mask_api.encode(np.asfortranarray(mask))
    canvas = np.full((H, W), 255, np.uint8)
    canvas[::3] = 2  # painting leaves unlabelled pixels of the shape as they were
    expected = canvas.copy()
    expected[mask_api.decode(rle).astype(bool)] = 4
    raster.paint_rle(canvas, rle, 4)
    np.testing.assert_array_equal(canvas, expected)
    counts = {"counts": uncompressed_rle(mask)}
    again = np.full((H, W), 255, np.uint8)
    raster.paint_rle(again, counts, 4)
    np.testing.assert_array_equal(again == 4, mask.astype(bool))
