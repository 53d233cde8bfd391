"""Mask PNGs (index and colour) and CVAT Segmentation mask 1.1 zips."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from PIL import Image

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, read_cvat_mask_zip, read_masks

OFFROAD6 = load_ontology("offroad6")
CLASSES = load_class_map(OFFROAD6)
RNG = np.random.default_rng(3)
INDEX = RNG.choice(np.array([0, 1, 2, 3, 4, 5, 255], np.uint8), size=(12, 16))


def png_bytes(array: np.ndarray, mode: str | None = None) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array, mode).save(buffer, format="PNG")
    return buffer.getvalue()


def test_index_png_and_palette_png(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.png").write_bytes(png_bytes(INDEX))
    palette = Image.fromarray(INDEX, "L").convert("P")
    palette.putpalette(list(range(256)) * 3)
    palette.save(tmp_path / "b.png")
    items = dict(read_masks(tmp_path, CLASSES))
    assert sorted(items) == ["b", "sub/a"]
    np.testing.assert_array_equal(items["sub/a"], INDEX)
    np.testing.assert_array_equal(items["b"], INDEX)


def test_colour_png_default_and_table(tmp_path):
    colours = np.zeros((256, 3), np.uint8)
    colours[:6] = OFFROAD6.colors
    rgb = colours[INDEX]
    (tmp_path / "a.png").write_bytes(png_bytes(rgb))
    # Black (unlabelled here) is no ontology colour: the default table refuses it ...
    with pytest.raises(FewshotError, match=r"colour \(0,0,0\) not in the colour table"):
        list(read_masks(tmp_path, CLASSES))
    # ... and a colour table gives it (and the class colours) a meaning.
    table = tmp_path.parent / "colours.yaml"
    lines = [
        f"{n}: [{r}, {g}, {b}]"
        for n, (r, g, b) in zip(OFFROAD6.classes, OFFROAD6.colors, strict=True)
    ]
    table.write_text("\n".join([*lines, "ignore: [[0, 0, 0], [1, 2, 3]]"]))
    [(name, label)] = list(read_masks(tmp_path, CLASSES, colours=table))
    assert name == "a"
    np.testing.assert_array_equal(label, INDEX)


def test_rgba_transparent_pixels_are_unlabelled(tmp_path):
    rgba = np.zeros((3, 4, 4), np.uint8)
    rgba[..., :3] = [9, 9, 9]  # no class colour, but transparent
    rgba[0, :2] = [*OFFROAD6.colors[4], 255]
    (tmp_path / "a.png").write_bytes(png_bytes(rgba))
    [(_, label)] = list(read_masks(tmp_path, CLASSES))
    expected = np.full((3, 4), 255, np.uint8)
    expected[0, :2] = 4
    np.testing.assert_array_equal(label, expected)
    rgba[2, 3, 3] = 255  # a painted pixel of no class colour is still an error
    (tmp_path / "a.png").write_bytes(png_bytes(rgba))
    with pytest.raises(FewshotError, match=r"\(9,9,9\)"):
        list(read_masks(tmp_path, CLASSES))


def test_index_values_through_a_table(tmp_path):
    raw = np.array([[7, 7, 9], [9, 0, 255]], np.uint8)
    (tmp_path / "a.png").write_bytes(png_bytes(raw))
    table = tmp_path / "t.yaml"
    table.write_text("Rock: 7\nSKY: 9\nignore: [0, 255]\n")
    map_yaml = tmp_path / "m.yaml"
    map_yaml.write_text("rock: obstacle\n")
    classes = load_class_map(OFFROAD6, map_yaml)
    [(_, label)] = list(read_masks(tmp_path / "a.png", classes, colours=table))
    np.testing.assert_array_equal(label, [[3, 3, 5], [5, 255, 255]])


def test_jpeg_and_bad_values_refused(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "a.jpg")
    with pytest.raises(FewshotError, match="JPEG masks are refused"):
        list(read_masks(tmp_path, CLASSES))
    (tmp_path / "a.jpg").unlink()
    (tmp_path / "b.png").write_bytes(png_bytes(np.array([[0, 9]], np.uint8)))
    with pytest.raises(FewshotError, match="index 9 is no class 0..5 nor 255"):
        list(read_masks(tmp_path, CLASSES))
    # A JPEG wearing a .png name is still a JPEG.
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "b.png", format="JPEG")
    with pytest.raises(FewshotError, match="JPEG"):
        list(read_masks(tmp_path, CLASSES))


def cvat_mask_zip(path, labelmap: str, masks: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("labelmap.txt", labelmap)
        archive.writestr("ImageSets/Segmentation/default.txt", "\n".join(masks))
        for name, rgb in masks.items():
            archive.writestr(f"SegmentationClass/{name}.png", png_bytes(rgb))
            archive.writestr(f"SegmentationObject/{name}.png", png_bytes(rgb))


LABELMAP = "# label:color_rgb:parts:actions\nbackground:0,0,0::\nRock:255,0,0::\nSky:0,0,255::\n"


def test_cvat_mask_zip_background(tmp_path):
    rgb = np.zeros((5, 6, 3), np.uint8)
    rgb[0] = [0, 0, 255]
    rgb[3:, 2:4] = [255, 0, 0]
    path = tmp_path / "export.zip"
    cvat_mask_zip(path, LABELMAP, {"dir/frame_1": rgb})
    map_yaml = tmp_path / "m.yaml"
    map_yaml.write_text("rock: obstacle\n")
    classes = load_class_map(OFFROAD6, map_yaml)
    [(name, label)] = list(read_cvat_mask_zip(path, classes))
    assert name == "dir/frame_1"
    expected = np.full((5, 6), 255, np.uint8)
    expected[0] = 5
    expected[3:, 2:4] = 3
    np.testing.assert_array_equal(label, expected)
    [(_, grounded)] = list(read_cvat_mask_zip(path, classes, background="ground"))
    np.testing.assert_array_equal(grounded, np.where(expected == 255, 0, expected))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export.zip", "m.yaml"]  # not extracted


def test_cvat_mask_zip_errors(tmp_path):
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = [9, 9, 9]
    path = tmp_path / "export.zip"
    cvat_mask_zip(path, LABELMAP, {"a": rgb})
    map_yaml = tmp_path / "m.yaml"
    map_yaml.write_text("rock: obstacle\n")
    with pytest.raises(FewshotError, match=r"colour \(9,9,9\) not in labelmap.txt"):
        list(read_cvat_mask_zip(path, load_class_map(OFFROAD6, map_yaml)))
    with pytest.raises(FewshotError, match="'Rock' is no class"):
        list(read_cvat_mask_zip(path, CLASSES))
    path.write_bytes(b"not a zip")
    with pytest.raises(FewshotError, match="not a readable zip"):
        list(read_cvat_mask_zip(path, CLASSES))
