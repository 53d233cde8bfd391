"""`fewshot ingest`: exports into dataset folders, through the real CLI."""

from __future__ import annotations

import json
import zipfile

import cv2
import numpy as np
import pytest
from conftest import assert_one_line_error

from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import read_label

H, W = 24, 32


@pytest.fixture
def images(tmp_path):
    folder = tmp_path / "images"
    (folder / "day1").mkdir(parents=True)
    rng = np.random.default_rng(0)
    cv2.imwrite(str(folder / "a.jpg"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    cv2.imwrite(str(folder / "day1" / "frame_1.png"), rng.integers(0, 255, (H, W, 3), np.uint8))
    return folder


def cvat_xml(tmp_path, body_a: str, name_b: str = "day1/frame_1.png") -> str:
    path = tmp_path / "annotations.xml"
    path.write_text(
        "<annotations><version>1.1</version>"
        f'<image id="0" name="a.jpg" width="{W}" height="{H}">{body_a}</image>'
        f'<image id="1" name="{name_b}" width="{W}" height="{H}">'
        '<polygon label="Sky" points="0,0;32,0;32,6;0,6" z_order="0"/></image></annotations>'
    )
    return path


def leftovers(tmp_path):
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".out"))


def test_cvat_xml_ingest(tmp_path, images, cli):
    export = cvat_xml(tmp_path, '<box label="Rock" xtl="4" ytl="4" xbr="12" ybr="10"/>')
    label_map = tmp_path / "map.yaml"
    label_map.write_text("rock: obstacle\n")
    dst = tmp_path / "out"
    result = cli(
        "ingest",
        "cvat-xml",
        export,
        dst,
        "--images",
        images,
        "--ontology",
        "offroad6",
        "--label-map",
        label_map,
        "--biome",
        "forest",
    )
    assert result.code == 0, result.stderr
    assert str(dst) in result.stdout
    data = read_dataset(dst)
    assert data.ontology.name == "offroad6" and data.info.biome == "forest"
    assert list(data.manifest["id"]) == ["a", "day1__frame_1"]
    assert set(data.manifest["biome"]) == {"forest"}
    assert set(data.manifest["source"]) == {"cvat-xml"}
    a, b = data.samples()
    assert a.image.read_bytes() == (images / "a.jpg").read_bytes()  # copied unchanged
    assert b.image.suffix == ".png"
    label = data.read_label(a)
    expected = np.full((H, W), 255, np.uint8)
    expected[4:10, 4:12] = 3
    np.testing.assert_array_equal(label, expected)
    assert (data.read_label(b)[:6] == 5).all() and (data.read_label(b)[6:] == 255).all()


def test_labelme_windows_path_and_label_studio_upload_prefix(tmp_path, images, cli):
    labelme = tmp_path / "labelme"
    labelme.mkdir()
    (labelme / "a.json").write_text(
        json.dumps(
            {
                "shapes": [
                    {"label": "water", "points": [[2, 2], [10, 10]], "shape_type": "rectangle"}
                ],
                "imagePath": "C:\\Users\\me\\photos\\a.jpg",
                "imageHeight": H,
                "imageWidth": W,
            }
        )
    )
    result = cli(
        "ingest", "labelme", labelme, tmp_path / "lm", "--images", images, "--ontology", "offroad6"
    )
    assert result.code == 0, result.stderr
    [sample] = read_dataset(tmp_path / "lm").samples()
    assert sample.id == "a" and (read_label(sample.label)[2:11, 2:11] == 4).all()

    value = {"points": [[0, 0], [100, 0], [100, 50]], "polygonlabels": ["Grass"]}
    tasks = [
        {
            "id": 1,
            "data": {"image": "/data/upload/2/0a1b2c3d-frame_1.png"},
            "annotations": [
                {
                    "result": [
                        {
                            "type": "polygonlabels",
                            "value": value,
                            "original_width": W,
                            "original_height": H,
                        }
                    ]
                }
            ],
        }
    ]
    (tmp_path / "ls.json").write_text(json.dumps(tasks))
    result = cli(
        "ingest",
        "label-studio",
        tmp_path / "ls.json",
        tmp_path / "ls",
        "--images",
        images,
        "--ontology",
        "offroad6",
    )
    assert result.code == 0, result.stderr
    [sample] = read_dataset(tmp_path / "ls").samples()
    assert sample.id == "day1__frame_1"
    assert read_label(sample.label)[1, 30] == 1 and read_label(sample.label)[10, 2] == 255


def test_cvat_mask_zip_and_mask_pngs(tmp_path, images, cli):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:5] = [0, 0, 255]
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    export = tmp_path / "masks.zip"
    with zipfile.ZipFile(export, "w") as archive:
        archive.writestr("labelmap.txt", "background:0,0,0::\nsky:0,0,255::\n")
        archive.writestr("SegmentationClass/a.png", png.tobytes())
    result = cli(
        "ingest",
        "cvat-mask",
        export,
        tmp_path / "cm",
        "--images",
        images,
        "--ontology",
        "offroad6",
        "--background",
        "grass",
    )
    assert result.code == 0, result.stderr
    [sample] = read_dataset(tmp_path / "cm").samples()
    label = read_label(sample.label)
    assert (label[:5] == 5).all() and (label[5:] == 1).all()
    assert not (tmp_path / "SegmentationClass").exists()

    masks = tmp_path / "pngs"
    (masks / "day1").mkdir(parents=True)
    index = np.full((H, W), 255, np.uint8)
    index[10:, :8] = 2
    cv2.imwrite(str(masks / "day1" / "frame_1.png"), index)
    result = cli(
        "ingest", "masks", masks, tmp_path / "mk", "--images", images, "--ontology", "offroad6"
    )
    assert result.code == 0, result.stderr
    [sample] = read_dataset(tmp_path / "mk").samples()
    np.testing.assert_array_equal(read_label(sample.label), index)


def test_coco_ingest_with_ontology_yaml_path(tmp_path, images, cli):
    ontology = tmp_path / "mine.yaml"
    ontology.write_text("name: mine\nclasses:\n  - {name: rock, color: [1, 2, 3]}\n")
    coco = {
        "images": [{"id": 1, "file_name": "a.jpg", "width": W, "height": H}],
        "categories": [{"id": 5, "name": "Rock"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 5, "segmentation": [[0, 0, 8, 0, 8, 8, 0, 8]]}
        ],
    }
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    result = cli(
        "ingest",
        "coco",
        tmp_path / "coco.json",
        tmp_path / "co",
        "--images",
        images,
        "--ontology",
        ontology,
    )
    assert result.code == 0, result.stderr
    ontology.unlink()  # the dataset carries its ontology inline
    data = read_dataset(tmp_path / "co")
    assert data.ontology.classes == ("rock",)
    assert (data.read_label(data.samples()[0])[:8, :8] == 0).all()


def test_unknown_label_name_writes_nothing(tmp_path, images, cli):
    export = cvat_xml(tmp_path, '<box label="Dragon" xtl="4" ytl="4" xbr="12" ybr="10"/>')
    result = cli(
        "ingest", "cvat-xml", export, tmp_path / "out", "--images", images, "--ontology", "offroad6"
    )
    assert_one_line_error(result, "annotations.xml", "'Dragon'", "--label-map")
    assert not (tmp_path / "out").exists() and leftovers(tmp_path) == []


def test_missing_images_are_all_named(tmp_path, images, cli):
    export = cvat_xml(tmp_path, "", name_b="night/missing_1.png")
    (images / "a.jpg").unlink()
    result = cli(
        "ingest", "cvat-xml", export, tmp_path / "out", "--images", images, "--ontology", "offroad6"
    )
    assert_one_line_error(result, "annotations.xml", "not found under", "a.jpg", "missing_1.png")
    assert not (tmp_path / "out").exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("fmt", "content", "fragment"),
    [
        ("cvat-xml", "<annotations><image", "malformed XML"),
        ("coco", '{"images": [1, 2', "malformed JSON"),
        ("label-studio", "[{]", "malformed JSON"),
        ("labelme", "{", "malformed JSON"),
    ],
)
def test_malformed_exports(tmp_path, images, cli, fmt, content, fragment):
    export = tmp_path / ("export.xml" if fmt == "cvat-xml" else "export.json")
    export.write_text(content)
    result = cli(
        "ingest", fmt, export, tmp_path / "out", "--images", images, "--ontology", "offroad6"
    )
    assert_one_line_error(result, str(export), fragment)
    assert not (tmp_path / "out").exists()


def test_other_bad_input(tmp_path, images, cli):
    def run(*extra, export=None, fmt="cvat-xml"):
        export = export or cvat_xml(tmp_path, '<box label="sky" xtl="0" ytl="0" xbr="4" ybr="4"/>')
        return cli(
            "ingest",
            fmt,
            export,
            tmp_path / "out",
            "--images",
            images,
            "--ontology",
            "offroad6",
            *extra,
        )

    assert_one_line_error(run(fmt="pascal"), "pascal", "unknown format")
    bad_map = tmp_path / "map.yaml"
    bad_map.write_text("rock: lava\n")
    assert_one_line_error(run("--label-map", bad_map), "map.yaml", "'lava'")
    assert_one_line_error(run("--stroke-width", "0"), "--stroke-width")
    assert_one_line_error(run("--ontology", "nope"), "nope", "no such ontologies config")
    wrong = cvat_xml(tmp_path, "").read_text().replace(f'width="{W}"', 'width="99"', 1)
    (tmp_path / "wrong.xml").write_text(wrong)
    assert_one_line_error(run(export=tmp_path / "wrong.xml"), "99x24", "32x24")
    zipped = tmp_path / "m.zip"
    with zipfile.ZipFile(zipped, "w") as archive:
        archive.writestr("labelmap.txt", "background:0,0,0::\n")
    assert_one_line_error(run("--background", "lava", fmt="cvat-mask", export=zipped), "lava")
    (tmp_path / "out").mkdir()
    assert_one_line_error(run(), "out", "already exists")
    assert leftovers(tmp_path) == []


def test_zipped_cvat_and_coco_downloads_are_read_in_place(tmp_path, images, cli):
    xml = cvat_xml(tmp_path, '<box label="sky" xtl="0" ytl="0" xbr="4" ybr="4"/>')
    download = tmp_path / "task_1-cvat for images 1.1.zip"
    with zipfile.ZipFile(download, "w") as archive:
        archive.write(xml, "annotations.xml")
    result = cli(
        "ingest",
        "cvat-xml",
        download,
        tmp_path / "out",
        "--images",
        images,
        "--ontology",
        "offroad6",
    )
    assert result.code == 0, result.stderr
    assert (read_label(read_dataset(tmp_path / "out").samples()[0].label)[:4, :4] == 5).all()
    coco = {
        "images": [{"id": 1, "file_name": "a.jpg", "width": W, "height": H}],
        "categories": [{"id": 1, "name": "water"}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 3, 3]}],
    }
    coco_zip = tmp_path / "coco.zip"
    with zipfile.ZipFile(coco_zip, "w") as archive:
        archive.writestr("annotations/instances_default.json", json.dumps(coco))
        archive.writestr("annotations/person_keypoints_default.json", "{}")
    result = cli(
        "ingest", "coco", coco_zip, tmp_path / "co", "--images", images, "--ontology", "offroad6"
    )
    assert result.code == 0, result.stderr
    assert (read_label(read_dataset(tmp_path / "co").samples()[0].label)[:3, :3] == 4).all()
    with zipfile.ZipFile(coco_zip, "w") as archive:
        archive.writestr("a.json", "{}")
        archive.writestr("b.json", "{}")
    result = cli(
        "ingest", "coco", coco_zip, tmp_path / "c2", "--images", images, "--ontology", "offroad6"
    )
    assert_one_line_error(result, "coco.zip", "several", "a.json")
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["co", "images", "out"]


def test_same_image_twice_is_an_error(tmp_path, images, cli):
    export = cvat_xml(tmp_path, "", name_b="a.jpg")
    result = cli(
        "ingest", "cvat-xml", export, tmp_path / "out", "--images", images, "--ontology", "offroad6"
    )
    assert_one_line_error(result, "annotations.xml", "both become sample 'a'")
