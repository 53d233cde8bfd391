"""What a labeller saves: pre-annotations scored against a frame's ground truth."""

from __future__ import annotations

import math

import numpy as np
from pycocotools import mask as coco_mask

from fewshot_seg.select.preannotate import confident_polygons, preannotation_score, rasterise


def test_rasterise_paints_by_z_order_as_pycocotools_does():
    # A 20x30 frame: class 1 everywhere, a class 3 block inside it, an unassigned band.
    classes = np.full((20, 30), 1, np.uint8)
    classes[5:12, 8:20] = 3
    classes[:, 26:] = 255
    polygons = confident_polygons(classes, num_classes=6, epsilon_px=0.0, min_area_px=1)
    painted = rasterise(polygons, 20, 30)
    # The reference: each polygon through pycocotools' own frPyObjects/decode, in z order.
    expected = np.full((20, 30), 255, np.uint8)
    for p in sorted(polygons, key=lambda p: p.z_order):
        rle = coco_mask.frPyObjects([p.points.ravel().astype(np.float64).tolist()], 20, 30)
        expected[coco_mask.decode(coco_mask.merge(rle)).astype(bool)] = p.class_index
    np.testing.assert_array_equal(painted, expected)
    np.testing.assert_array_equal(painted, classes)  # exact outlines give the map back


def test_preannotation_score_by_hand():
    pre = np.array([[1, 1, 255], [3, 3, 255]], np.uint8)
    truth = np.array([[1, 2, 1], [3, 255, 255]], np.uint8)
    share, accuracy = preannotation_score(pre, truth)
    assert share == 4 / 6
    # Pre-annotated pixels with a true class: (0,0) right, (0,1) wrong, (1,0) right.
    assert accuracy == 2 / 3
    share, accuracy = preannotation_score(np.full((2, 2), 255, np.uint8), truth[:, :2])
    assert share == 0 and math.isnan(accuracy)
