"""CVAT for images / video 1.1 XML: hand-written exports against independent geometry.

Rotated boxes, ellipses, polygons and <mask> RLE are checked against CVAT's own export
(fixtures/cvat_datumaro/: CVAT's transforms on CVAT's datumaro, and PyPI datumaro's own CVAT
importer; see its make_fixture.py).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from skimage.measure import points_in_poly

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import ReadReport, load_class_map, read_cvat_xml

H, W = 60, 80
OFFROAD6 = load_ontology("offroad6")
PEER = Path(__file__).parent / "fixtures" / "cvat_datumaro"
with np.load(PEER / "cvat.npz") as _npz:
    CVAT = dict(_npz)  # CVAT's "Segmentation mask 1.1" export of each shape
with np.load(PEER / "datumaro.npz") as _npz:
    DATUMARO = dict(_npz)  # PyPI datumaro's own reading of the boxes, polygons, an ellipse
PEER_SHAPES = [
    (Path(image.get("name")).stem, k, shape)
    for image in ET.parse(PEER / "annotations.xml").getroot().iter("image")
    for k, shape in enumerate(image)
]


def centres_inside(vertices: np.ndarray, height: int = H, width: int = W) -> np.ndarray:
    """(H, W) bool: pixel centres (x + 0.5, y + 0.5) inside the polygon."""
    yy, xx = np.mgrid[0:height, 0:width]
    pts = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], axis=1)
    return points_in_poly(pts, vertices).reshape(height, width)


def far_from_border(inside: np.ndarray, px: int = 2) -> np.ndarray:
    """Pixels at least ``px`` pixels from the shape's border (inside-ness constant nearby)."""
    size = 2 * px + 1
    return ndimage.minimum_filter(inside, size) == ndimage.maximum_filter(inside, size)


def cvat_xml(body: str, width: int = W, height: int = H, name: str = "a.jpg") -> str:
    return (
        '<?xml version="1.0" encoding="utf-8"?>\n<annotations><version>1.1</version>'
        "<meta><task><labels><label><name>Rock</name></label></labels></task></meta>"
        f'<image id="0" name="{name}" width="{width}" height="{height}">{body}</image>'
        "</annotations>"
    )


def read_one(tmp_path, xml: str, stroke: float = 5.0, label_map: dict | None = None):
    path = tmp_path / "annotations.xml"
    path.write_text(xml)
    map_path = None
    if label_map:
        map_path = tmp_path / "map.yaml"
        map_path.write_text("\n".join(f"{k}: {v}" for k, v in label_map.items()))
    classes = load_class_map(OFFROAD6, map_path)
    items = list(read_cvat_xml(path, classes, stroke_width=stroke))
    assert len(items) == 1
    return items[0]


def test_polygon_matches_geometry_and_clips_past_border(tmp_path):
    # A triangle running past the right and bottom border: clipped, not wrapped around.
    vertices = np.array([[10.3, 5.7], [95.0, 20.2], [40.6, 75.0]])
    points = ";".join(f"{x},{y}" for x, y in vertices)
    name, label = read_one(tmp_path, cvat_xml(f'<polygon label="grass" points="{points}"/>'))
    assert name == "a.jpg" and label.shape == (H, W) and label.dtype == np.uint8
    inside = centres_inside(vertices)
    far = far_from_border(inside)
    expected = np.where(inside, 1, 255)
    assert far.sum() > 0.8 * H * W
    np.testing.assert_array_equal(label[far], expected[far])
    assert set(np.unique(label)) == {1, 255}
    # Wrapping would put labels in the first columns (column-major RLE overflow).
    assert (label[:, :5] == 255).all()


def test_integer_polygon_covers_pixel_corners_exactly(tmp_path):
    xml = cvat_xml('<polygon label="water" points="2,3;12,3;12,9;2,9"/>')
    _, label = read_one(tmp_path, xml)
    expected = np.full((H, W), 255, np.uint8)
    expected[3:9, 2:12] = 4
    np.testing.assert_array_equal(label, expected)


def test_z_order_then_document_order(tmp_path):
    body = (
        '<box label="sky" xtl="0" ytl="0" xbr="40" ybr="40" z_order="2"/>'
        '<box label="grass" xtl="20" ytl="20" xbr="60" ybr="60" z_order="1"/>'
        '<box label="ground" xtl="30" ytl="0" xbr="50" ybr="10" z_order="2"/>'
        '<box label="water" xtl="10" ytl="10" xbr="15" ybr="15" z_order="0"/>'
    )
    _, label = read_one(tmp_path, cvat_xml(body))
    assert label[25, 25] == 5  # sky (z 2) over grass (z 1) although grass comes later
    assert label[45, 45] == 1  # grass alone
    assert label[5, 35] == 0  # same z as sky: the later one (ground) wins
    assert label[12, 12] == 5  # water (z 0) is painted first and covered by sky
    assert label[55, 5] == 255


@functools.cache
def peer_labels() -> dict[str, np.ndarray]:
    """The package's class masks of the peer fixture's images, by image stem."""
    items = read_cvat_xml(PEER / "annotations.xml", load_class_map(OFFROAD6))
    return {Path(name).stem: label for name, label in items}


def package_mask(image: str, shape: ET.Element) -> np.ndarray:
    """The pixels the package gives the shape's class (no two fixture shapes overlap)."""
    return peer_labels()[image] == load_class_map(OFFROAD6).index(shape.get("label"), "x")


def close_to_outline(ours: np.ndarray, theirs: np.ndarray, max_dist: float, max_frac: float):
    """Whether two masks differ only near ``theirs``' outline, and in few pixels.

    Every pixel labelled by one mask only must lie within ``max_dist`` pixels (centre to
    centre) of a pixel on the other side of ``theirs``' outline, and there must be at most
    ``max_frac`` of ``theirs``' pixels of them. Everywhere else the masks agree exactly.
    """
    differ = ours ^ theirs
    to_outline = np.where(
        theirs, ndimage.distance_transform_edt(theirs), ndimage.distance_transform_edt(~theirs)
    )
    return bool((to_outline[differ] <= max_dist).all() and differ.sum() <= max_frac * theirs.sum())


def cvat_ellipse_slack(shape: ET.Element) -> float:
    """How far (px) CVAT's exported ellipse may stray from the exact one, from CVAT's code.

    CVAT's EllipsesToMasks draws cv2.ellipse(centre=(round(cx), round(cy)), axes=(round(rx),
    round(ry))): on pixel indices, so its centre is at round(c) + 0.5 in the corner
    convention (off by up to 1 px), its axes are whole pixels (off by up to 0.5), and the
    fill takes every pixel its outline touches (up to 1 px beyond the exact ellipse).
    """
    cx, cy, rx, ry = (float(shape.get(k)) for k in ("cx", "cy", "rx", "ry"))
    centre = np.hypot(round(cx) + 0.5 - cx, round(cy) + 0.5 - cy)
    return 1.0 + centre + max(abs(round(rx) - rx), abs(round(ry) - ry))


# CVAT's cv2 fill is larger than the exact ellipse by about one pixel of outline: 21, 41
# and 34 pixels differ, 9 %, 11 % and 16 % of CVAT's 237, 390 and 217 (the smallest the
# most); the negative controls differ in 28 % or more.
ELLIPSE_MAX_FRAC = 0.2


@pytest.mark.parametrize(
    ("image", "k", "shape"),
    [s for s in PEER_SHAPES if s[2].tag in ("box", "polygon", "mask")],
    ids=lambda v: v.tag if isinstance(v, ET.Element) else str(v),
)
def test_boxes_polygons_and_masks_as_cvats_export(image, k, shape):
    # CVAT's own geometry (RotatedBoxesToPolygons: clockwise on screen about the centre;
    # its <mask> RLE), rasterised by pycocotools as the package does: exactly equal.
    ours = package_mask(image, shape)
    assert ours.any()
    np.testing.assert_array_equal(ours, CVAT[f"{image}.{k}.cvat"])
    if shape.tag == "box":  # PyPI datumaro's importer: RotatedBbox.as_polygon, the same
        np.testing.assert_array_equal(ours, DATUMARO[f"{image}.{k}.datumaro"])
    if shape.tag == "polygon":
        # PyPI datumaro 1.x keeps polygon points as float32 (CVAT's datumaro fork, above,
        # as float64): pycocotools then flips 3 of the 463 pixels, on the outline.
        theirs = DATUMARO[f"{image}.{k}.datumaro"]
        assert close_to_outline(ours, theirs, max_dist=1.0, max_frac=0.01)


@pytest.mark.parametrize(
    ("image", "k", "shape"),
    [s for s in PEER_SHAPES if s[2].tag == "ellipse"],
    ids=lambda v: v.get("rotation", "0") if isinstance(v, ET.Element) else str(v),
)
def test_ellipses_as_cvats_export_up_to_its_rounding(image, k, shape):
    ours = package_mask(image, shape)
    theirs = CVAT[f"{image}.{k}.cvat"]
    # The package draws the exact ellipse (a polygon with sub-pixel vertices); CVAT rounds
    # it to whole pixels (cvat_ellipse_slack): they may differ only that close to CVAT's
    # outline, and in at most ELLIPSE_MAX_FRAC of its pixels.
    assert close_to_outline(ours, theirs, cvat_ellipse_slack(shape), ELLIPSE_MAX_FRAC)
    if not float(shape.get("rotation", 0)):  # datumaro's Ellipse: a 720-point polygon
        np.testing.assert_array_equal(ours, DATUMARO[f"{image}.{k}.datumaro"])


CONTROLS = [
    (image, k, shape, what)
    for image, k, shape in PEER_SHAPES
    for what in ("mirrored", "about_corner", "swapped", "shifted")
    if f"{image}.{k}.{what}" in CVAT
]


@pytest.mark.parametrize(
    ("image", "k", "shape", "what"),
    CONTROLS,
    ids=[f"{i}-{k}-{s.tag}-{w}" for i, k, s, w in CONTROLS],
)
def test_wrong_geometry_is_told_apart(image, k, shape, what):
    # Negative controls, made by CVAT's own code from a wrong reading of the shape (rotation
    # the other way, a box turned about its corner, an ellipse's radii swapped or its centre
    # 2 px off): the checks above must reject each, even with the ellipses' slack for boxes.
    ours = package_mask(image, shape)
    slack = cvat_ellipse_slack(shape) if shape.tag == "ellipse" else 1.0
    assert close_to_outline(ours, CVAT[f"{image}.{k}.cvat"], slack, ELLIPSE_MAX_FRAC)
    assert not close_to_outline(ours, CVAT[f"{image}.{k}.{what}"], slack, ELLIPSE_MAX_FRAC)


def test_class_masks_as_cvats_export():
    # CVAT's whole export (merge_instance_segments, voc_segmentation): equal but for the
    # ellipses' outlines, checked above.
    classes = load_class_map(OFFROAD6)
    for image, label in peer_labels().items():
        names = CVAT[f"{image}.labels"]
        expected = np.full((H, W), 255, np.uint8)
        for index, name in enumerate(names):
            expected[CVAT[f"{image}.class_mask"] == index] = classes.index(str(name), "x")
        ellipses = np.zeros((H, W), bool)
        for i, k, shape in PEER_SHAPES:
            if i == image and shape.tag == "ellipse":
                ellipses |= CVAT[f"{image}.{k}.cvat"] | package_mask(image, shape)
        np.testing.assert_array_equal(label[~ellipses], expected[~ellipses], err_msg=image)


@pytest.mark.parametrize("k", [0, 1])
def test_mask_rle_with_leading_zero_run(tmp_path, k):
    # CVAT's own <mask> RLE (MaskConverter.dm_mask_to_cvat_rle) and its decoding of it.
    [(_, _, shape)] = [s for s in PEER_SHAPES if s[:2] == ("c", k)]
    tight = CVAT[f"c.{k}.tight"]
    rle, width, height = shape.get("rle"), int(shape.get("width")), int(shape.get("height"))
    assert tight.shape == (height, width)
    # Either a real run of zeros first, or a zero-length one when the box starts labelled.
    assert (rle.split(",")[0].strip() == "0") == tight[0, 0] == (k == 0)
    body = (
        '<box label="grass" xtl="70" ytl="5" xbr="80" ybr="20" z_order="0"/>'
        f'<mask label="sky" rle="{rle}" left="77" top="10" width="{width}" height="{height}"'
        ' z_order="1"/>'
    )
    _, label = read_one(tmp_path, cvat_xml(body))
    expected = np.full((H, W), 255, np.uint8)
    expected[5:20, 70:80] = 1
    expected[10 : 10 + height, 77:80][tight[:, :3]] = 5  # clipped at the right border
    np.testing.assert_array_equal(label, expected)


def test_scribbles_are_stroked(tmp_path):
    body = (
        '<polyline label="ground" points="10.5,20.5;60.5,20.5"/>'
        '<points label="sky" points="30.5,45.5;50.5,45.5"/><tag label="grass"/>'
    )
    _, label = read_one(tmp_path, cvat_xml(body), stroke=5)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    # The line: pixels within 2 px of it are labelled, none beyond 3.5 px.
    dist_line = np.hypot(np.clip(xx, 10.5, 60.5) - xx, yy - 20.5)
    assert (label[dist_line <= 2.0] == 0).all()
    assert (label[dist_line > 3.5] != 0).all()
    for cx in (30.5, 50.5):
        dist = np.hypot(xx - cx, yy - 45.5)
        assert (label[dist <= 2.0] == 5).all()
    assert ((label == 5).sum()) < 2 * 30  # two dots of ~5 px diameter, not a line
    assert (label[np.hypot(xx - 40.5, yy - 45.5) < 3] == 255).all()
    # A wider stroke labels more.
    _, wide = read_one(tmp_path, cvat_xml(body), stroke=9)
    assert (wide == 0).sum() > (label == 0).sum() * 1.5


def test_label_names_are_normalised_and_mapped(tmp_path):
    body = (
        '<box label="High Vegetation" xtl="0" ytl="0" xbr="10" ybr="10"/>'
        '<box label="Person" xtl="5" ytl="5" xbr="20" ybr="20"/>'
    )
    _, label = read_one(
        tmp_path, cvat_xml(body), label_map={"high-vegetation": "vegetation", "Person": "ignore"}
    )
    assert label[2, 2] == 2
    assert label[7, 7] == 255 and label[15, 15] == 255  # ignore paints unlabelled


def test_video_tracks_skip_outside(tmp_path):
    xml = (
        "<annotations><version>1.1</version><meta><task><original_size><width>40</width>"
        "<height>30</height></original_size></task></meta>"
        '<track id="0" label="obstacle">'
        '<box frame="0" outside="0" xtl="0" ytl="0" xbr="10" ybr="10" z_order="0"/>'
        '<box frame="1" outside="1" xtl="0" ytl="0" xbr="10" ybr="10" z_order="0"/>'
        '<box frame="2" outside="0" xtl="20" ytl="10" xbr="30" ybr="20" z_order="0"/>'
        "</track>"
        '<track id="1" label="sky"><polygon frame="1" outside="0" points="0,0;40,0;40,5;0,5"'
        ' z_order="0"/></track></annotations>'
    )
    path = tmp_path / "video.xml"
    path.write_text(xml)
    items = dict(read_cvat_xml(path, load_class_map(OFFROAD6)))
    assert sorted(items) == ["frame_000000", "frame_000001", "frame_000002"]
    assert (items["frame_000000"][:10, :10] == 3).all()
    assert not (items["frame_000001"] == 3).any()  # outside="1": the object left the view
    assert (items["frame_000001"][:5] == 5).all()
    assert (items["frame_000002"][10:20, 20:30] == 3).all()
    assert items["frame_000002"].shape == (30, 40)


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ('<box label="Rock" xtl="0" ytl="0" xbr="5" ybr="5"/>', "'Rock'"),
        ('<polygon label="grass" points="1,2;3"/>', "malformed points"),
        ('<box label="grass" xtl="0" ytl="0" xbr="5"/>', "ybr"),
        ('<mask label="grass" rle="1, 2" left="0" top="0" width="2" height="2"/>', "sum to 3"),
    ],
)
def test_bad_shapes_raise(tmp_path, body, fragment):
    with pytest.raises(FewshotError) as info:
        read_one(tmp_path, cvat_xml(body))
    assert fragment in str(info.value)
    assert "annotations.xml" in str(info.value)


def test_malformed_xml(tmp_path):
    path = tmp_path / "annotations.xml"
    path.write_text(cvat_xml('<box label="grass"')[:-20])
    with pytest.raises(FewshotError, match="malformed XML"):
        list(read_cvat_xml(path, load_class_map(OFFROAD6)))
    path.write_text("<coco/>")
    with pytest.raises(FewshotError, match="not a CVAT XML export"):
        list(read_cvat_xml(path, load_class_map(OFFROAD6)))


def test_video_frames_with_every_track_outside_are_counted(tmp_path):
    xml = (
        "<annotations><version>1.1</version><meta><task><original_size><width>40</width>"
        "<height>30</height></original_size></task></meta>"
        '<track id="0" label="obstacle" group_id="0">'
        '<box frame="0" outside="0" xtl="0" ytl="0" xbr="10" ybr="10" z_order="0"/>'
        '<box frame="1" outside="1" xtl="0" ytl="0" xbr="10" ybr="10" z_order="0"/>'
        '<box frame="4" outside="1" xtl="0" ytl="0" xbr="10" ybr="10" z_order="0"/></track>'
        '<track id="1" label="sky"><polygon frame="0" outside="0" points="0,0;40,0;40,5;0,5"'
        ' z_order="0"/><polygon frame="1" outside="1" points="0,0;40,0;40,5;0,5" z_order="0"/>'
        '</track><tag frame="0" label="sunny" source="manual"/></annotations>'
    )
    path = tmp_path / "video.xml"
    path.write_text(xml)
    report = ReadReport()
    items = dict(read_cvat_xml(path, load_class_map(OFFROAD6), report=report))
    assert sorted(items) == ["frame_000000"]  # frames 1 and 4: every track outside
    assert report.unwritten == {"video frames with every track outside": 2}
    assert report.read == {"box": 1, "polygon": 1, "tag": 1}
    assert "not written: video frames with every track outside 2" in report.summary()


def test_group_takes_its_largest_members_label(tmp_path):
    body = (
        # Group 3: a small rock part (z 1) and a large grass part (z 0): one grass object,
        # each part still painted at its own z_order.
        '<box label="obstacle" xtl="30" ytl="30" xbr="36" ybr="36" group_id="3" z_order="1"/>'
        '<box label="water" xtl="0" ytl="25" xbr="80" ybr="40" z_order="0"/>'
        '<box label="grass" xtl="0" ytl="0" xbr="40" ybr="20" group_id="3" z_order="0"/>'
        # Group 5: equal areas, the first member's label wins.
        '<box label="sky" xtl="50" ytl="0" xbr="60" ybr="10" group_id="5"/>'
        '<box label="ground" xtl="65" ytl="0" xbr="75" ybr="10" group_id="5"/>'
        # A group of one keeps its label.
        '<box label="water" xtl="50" ytl="50" xbr="60" ybr="60" group_id="9"/>'
    )
    _, label = read_one(tmp_path, cvat_xml(body))
    expected = np.full((H, W), 255, np.uint8)
    expected[25:40, :] = 4
    expected[0:20, 0:40] = 1
    expected[30:36, 30:36] = 1  # above the water (z 1), with the group's label
    expected[0:10, 50:60] = 5
    expected[0:10, 65:75] = 5
    expected[50:60, 50:60] = 4
    np.testing.assert_array_equal(label, expected)
    with pytest.raises(FewshotError, match="group_id 'x' is not an integer"):
        read_one(
            tmp_path, cvat_xml('<box label="sky" xtl="0" ytl="0" xbr="4" ybr="4" group_id="x"/>')
        )


@pytest.mark.parametrize(
    ("xml", "fragment", "kind"),
    [
        (
            cvat_xml('<cuboid label="grass" z_order="0"/>'),
            "image a.jpg: unknown element <cuboid>",
            "<cuboid>",
        ),
        (
            cvat_xml("").replace("</annotations>", '<polygon label="sky"/></annotations>'),
            "unknown element <polygon> in <annotations>",
            "<polygon>",
        ),
        (
            "<annotations><meta><task><original_size><width>4</width><height>3</height>"
            '</original_size></task></meta><track id="2" label="grass"><skeleton frame="0" '
            'outside="0"/></track></annotations>',
            "<track id='2'>: unknown element <skeleton>",
            "<skeleton>",
        ),
    ],
)
def test_unknown_elements(tmp_path, xml, fragment, kind):
    path = tmp_path / "annotations.xml"
    path.write_text(xml)
    with pytest.raises(FewshotError, match="--skip-unknown") as info:
        list(read_cvat_xml(path, load_class_map(OFFROAD6)))
    assert fragment in str(info.value) and "annotations.xml" in str(info.value)
    report = ReadReport(skip_unknown=True)
    list(read_cvat_xml(path, load_class_map(OFFROAD6), report=report))
    assert report.skipped == {kind: 1}
