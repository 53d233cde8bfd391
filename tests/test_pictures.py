"""Issue 31 item 7: pictures that explain themselves.

The predicted class PNG opens as a picture (a palette PNG in the ontology's colours) and
still reads as indices; eval's "wrong class" is a colour no class has; the select preview
says "unassigned" as every other picture does; `bev.png` has a title. (`fewshot show`'s
legend: tests/test_show.py.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from conftest import REPO, run_cli
from PIL import Image

from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.evaluate import report
from tests.support.evaluate import make_checkpoint, make_dataset

ONTOLOGIES = sorted((REPO / "configs" / "ontologies").glob("*.yaml"))


#: Ontologies of LiDAR point labels only (SemanticKITTI's 34 colours crowd the RGB cube):
#: no image model predicts in them, so no error picture is drawn over their colours.
POINT_LABEL_ONTOLOGIES = ("semantic_kitti", "semantic_kitti_learning", "rellis_lidar",
                          "rellis_lidar_learning")  # fmt: skip


def _colours() -> list[tuple[str, tuple[int, int, int]]]:
    """Every class colour of the shipped image ontologies."""
    found = []
    for path in ONTOLOGIES:
        if path.stem in POINT_LABEL_ONTOLOGIES:
            continue
        for entry in yaml.safe_load(path.read_text())["classes"]:
            found.append((f"{path.stem}.{entry['name']}", tuple(entry.get("color", (0, 0, 0)))))
    return found


def test_the_predicted_class_png_is_a_palette_png_of_the_classes(tmp_path):
    """On main it was an 8-bit grey PNG of indices 0..5: a black picture in a viewer."""
    dataset = make_dataset(tmp_path / "data", count=2)
    checkpoint = make_checkpoint(tmp_path / "best.safetensors")
    out = tmp_path / "pred"
    result = run_cli("predict", checkpoint, dataset / "images", "--out", out, "--save-probs",
                     "--threshold", "0.2")  # fmt: skip
    assert result.code == 0, result.stderr
    ontology = load_ontology("offroad6")
    for png in sorted(out.glob("*.png")):
        with Image.open(png) as image:
            assert image.mode == "P"
            indices = np.array(image)  # a PIL reader gets the indices, unchanged
            palette = np.array(image.getpalette()[: 3 * 256]).reshape(-1, 3)
        probs = np.load(png.with_suffix(".npy")).astype(np.float32)  # float16 on disk
        expected = np.where(probs.max(0) >= 0.2, probs.argmax(0), 255)
        differ = indices != expected  # only where float16 rounding tied the two best classes
        top = np.take_along_axis(probs, np.minimum(indices, 5)[None], 0)[0]
        assert differ.mean() < 0.01 and (top[differ] == probs.max(0)[differ]).all()
        np.testing.assert_array_equal(palette[:6], ontology.colors)
        assert tuple(palette[255]) == report.UNASSIGNED_COLOUR
        assert set(np.unique(indices)) <= {0, 1, 2, 3, 4, 5, 255}


def test_the_wrong_class_colour_is_no_class_colour():
    """On main "wrong class" was (220, 30, 30), 10 from the obstacle red (230, 30, 30)."""
    for name, colour in _colours():  # every class of every shipped ontology
        distance = np.linalg.norm(np.subtract(report.WRONG_CLASS_COLOUR, colour))
        assert distance > 80, (name, colour)
    label = np.array([[0, 1], [3, 255]], np.uint8)
    pred = np.array([[0, 2], [6, 1]], np.int64)  # right, wrong, unassigned (C), unlabelled
    picture = report.error_picture(label, pred, 6)
    assert tuple(picture[0, 0]) == report.RIGHT_COLOUR
    assert tuple(picture[0, 1]) == report.WRONG_CLASS_COLOUR
    legend = report.legend(load_ontology("offroad6"), 640, errors=True)
    for colour in (report.RIGHT_COLOUR, report.WRONG_CLASS_COLOUR):
        assert (legend == colour).all(-1).sum() >= 100, colour  # explained in the legend


def test_the_select_preview_says_unassigned():
    from fewshot_seg.select.outputs import outline_legend_entries

    names = [name for name, _ in outline_legend_entries(load_ontology("offroad6"))]
    assert names[-1] == report.UNASSIGNED_LEGEND == "unassigned (below threshold)"
    assert not any("unsure" in name for name in names)


def test_the_top_view_has_a_title(tmp_path: Path):
    """On main the band above the view was blank."""
    from fewshot_seg.formats import top_view

    ontology = load_ontology("offroad6")
    ix, iy = np.meshgrid(np.arange(0, 40), np.arange(0, 30), indexing="ij")
    index = np.stack([ix.ravel(), iy.ravel(), np.zeros(ix.size, int)], axis=1)
    cls = np.zeros(len(index), np.int16)
    path = tmp_path / "bev.png"
    top_view.write_bev(path, index, cls, ontology=ontology, voxel_size=0.5)
    picture = np.asarray(Image.open(path).convert("RGB"))
    band = picture[:20, 56 : 56 + 256]  # above the view, left of the legend
    assert (band < 100).all(-1).sum() > 100  # black text
    assert top_view.bev_title(len(index), 0.5).startswith(
        "top view: class of the highest voxel (1200 voxels of 0.5 m)"
    )
