"""LabelMe JSON: every shape type, against independent geometry."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest
from PIL import Image

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, read_labelme

H, W = 50, 70
CLASSES = load_class_map(load_ontology("offroad6"))
YY, XX = np.mgrid[0:H, 0:W].astype(float)  # PIL draws pixel centres at integer coordinates


def doc(shapes, image_path="a.jpg"):
    return {
        "version": "5.4.1",
        "flags": {},
        "shapes": [
            {"label": label, "points": points, "shape_type": kind, "flags": {}, **extra}
            for label, kind, points, extra in shapes
        ],
        "imagePath": image_path,
        "imageData": None,
        "imageHeight": H,
        "imageWidth": W,
    }


def write(tmp_path, document, name="a.json"):
    path = tmp_path / name
    path.write_text(json.dumps(document))
    return path


def segment_distance(ax, ay, bx, by, caps=True):
    """Distance of each pixel centre to a segment.

    Without caps, inf beyond its ends (PIL, and so labelme, draws wide lines with flat ends).
    """
    d = np.array([bx - ax, by - ay])
    t = ((XX - ax) * d[0] + (YY - ay) * d[1]) / (d @ d)
    dist = np.hypot(XX - (ax + np.clip(t, 0, 1) * d[0]), YY - (ay + np.clip(t, 0, 1) * d[1]))
    return dist if caps else np.where((t >= 0) & (t <= 1), dist, np.inf)


def test_circle_linestrip_rectangle_point_and_polygon(tmp_path):
    shapes = [
        ("grass", "rectangle", [[60, 45], [40, 30]], {}),  # corners in either order
        ("water", "circle", [[20, 20], [28, 26]], {}),  # radius 10
        ("ground", "linestrip", [[5, 45], [35, 45], [35, 35]], {}),
        ("sky", "point", [[60, 5]], {}),
        ("obstacle", "polygon", [[45, 2], [55, 2], [50, 15]], {}),
        ("vegetation", "oriented_rectangle", [[2, 2], [8, 2], [8, 6], [2, 6]], {}),
    ]
    [(name, label)] = list(read_labelme(write(tmp_path, doc(shapes)), CLASSES, stroke_width=5))
    assert name == "a.jpg" and label.shape == (H, W)
    inside = lambda d, r: d <= r - 1  # noqa: E731 - well inside
    outside = lambda d, r: d >= r + 1  # noqa: E731
    circle = np.hypot(XX - 20, YY - 20)
    assert (label[inside(circle, 10)] == 4).all()
    assert not (label[outside(circle, 10)] == 4).any()
    line = np.minimum(segment_distance(5, 45, 35, 45), segment_distance(35, 45, 35, 35))
    band = np.minimum(
        segment_distance(5, 45, 35, 45, caps=False), segment_distance(35, 45, 35, 35, caps=False)
    )
    assert (label[inside(band, 2.5)] == 0).all()
    assert not (label[outside(line, 2.5)] == 0).any()
    dot = np.hypot(XX - 60, YY - 5)
    assert (label[inside(dot, 2.5)] == 5).all() and not (label[outside(dot, 2.5)] == 5).any()
    assert (label[30:46, 40:61] == 1).all()  # PIL rectangles include both corners
    assert label[29, 50] == 255 and label[38, 39] == 255
    assert (label[3:10, 49:52] == 3).all()
    assert label[14, 45] == 255
    assert (label[2:7, 2:9] == 2).all() and label[7, 5] == 255 and label[4, 9] == 255


def test_mask_shape_and_windows_image_path(tmp_path):
    box = np.zeros((6, 8), np.uint8)
    box[1:5, 2:6] = 1
    buffer = io.BytesIO()
    Image.fromarray(box.astype(bool)).save(buffer, format="PNG")
    shapes = [
        ("sky", "polygon", [[0, 0], [69, 0], [69, 20], [0, 20]], {}),
        (
            "water",
            "mask",
            [[10, 12], [17, 17]],
            {"mask": base64.b64encode(buffer.getvalue()).decode()},
        ),
    ]
    path = write(tmp_path, doc(shapes, image_path="..\\photos\\day 1\\b.jpg"))
    [(name, label)] = list(read_labelme(path, CLASSES, stroke_width=5))
    assert name == "../photos/day 1/b.jpg"
    np.testing.assert_array_equal(label[12:18, 10:18] == 4, box.astype(bool))
    assert label[12, 10] == 5  # mask pixels that are 0 leave what was under them
    assert label[30, 30] == 255


def test_folder_of_files_in_name_order(tmp_path):
    write(tmp_path, doc([("sky", "point", [[1, 1]], {})], "b.png"), "2.json")
    write(tmp_path, doc([("grass", "point", [[1, 1]], {})], "a.png"), "1.json")
    names = [name for name, _ in read_labelme(tmp_path, CLASSES)]
    assert names == ["a.png", "b.png"]


@pytest.mark.parametrize(
    ("shapes", "fragment"),
    [
        ([("grass", "circle", [[1, 1]], {})], "needs 2 points"),
        ([("grass", "polygon", [[1, 1], [2, 2]], {})], "more than 2 points"),
        ([("grass", "cuboid", [[1, 1]], {})], "unknown shape_type"),
        ([("tree house", "point", [[1, 1]], {})], "'tree house'"),
    ],
)
def test_bad_shapes(tmp_path, shapes, fragment):
    path = write(tmp_path, doc(shapes))
    with pytest.raises(FewshotError) as info:
        list(read_labelme(path, CLASSES))
    assert fragment in str(info.value) and "a.json" in str(info.value)


def test_malformed_json_and_not_labelme(tmp_path):
    (tmp_path / "a.json").write_text("{")
    with pytest.raises(FewshotError, match="malformed JSON"):
        list(read_labelme(tmp_path, CLASSES))
    (tmp_path / "a.json").write_text('{"shapes": []}')
    with pytest.raises(FewshotError, match="not a LabelMe file"):
        list(read_labelme(tmp_path, CLASSES))
