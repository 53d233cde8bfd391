"""`fewshot show`: overlays and the contact sheet."""

from __future__ import annotations

import numpy as np
from conftest import assert_one_line_error

from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import read_rgb, write_rgb
from fewshot_seg.labels.show import MIN_LEGEND_WIDTH, overlay

OFFROAD6 = load_ontology("offroad6")


def make_dataset(path, count=5, size=(30, 40)):
    rng = np.random.default_rng(0)
    pictures = {}
    with DatasetWriter(path, DatasetInfo("toy", "offroad6")) as writer:
        for i in range(count):
            rgb = rng.integers(0, 255, (*size, 3), dtype=np.uint8)
            label = np.full(size, 255, np.uint8)
            label[5:15, 5 + i : 20 + i] = i % 6
            write_rgb(writer.root / f"images/s{i}.png", rgb)
            writer.add(
                id=f"s{i}", image=f"images/s{i}.png", label=writer.write_label(f"s{i}", label)
            )
            pictures[f"s{i}"] = (rgb, label)
    return pictures


def test_overlay_leaves_unlabelled_pixels_clear():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    label = np.full((20, 30), 255, np.uint8)
    label[4:16, 6:20] = 3
    out = overlay(rgb, label, ontology=OFFROAD6, alpha=0.5)
    np.testing.assert_array_equal(out[label == 255], rgb[label == 255])
    inner = np.zeros_like(label, bool)
    inner[5:15, 7:19] = True
    expected = np.round(0.5 * rgb[inner] + 0.5 * OFFROAD6.colors[3].astype(float))
    np.testing.assert_allclose(out[inner], expected, atol=1)
    assert (out[4, 10] == OFFROAD6.colors[3]).all()  # the region outline in full colour


def test_show_writes_overlays_and_contact_sheet(tmp_path, cli):
    pictures = make_dataset(tmp_path / "data")
    result = cli("show", tmp_path / "data", "--out", tmp_path / "view", "--n", "3")
    assert result.code == 0, result.stderr
    files = sorted(p.name for p in (tmp_path / "view").iterdir())
    assert files == ["contact_sheet.png", "s0.png", "s2.png", "s4.png"]  # spread out
    for name in ("s0", "s2", "s4"):
        rgb, label = pictures[name]
        written = read_rgb(tmp_path / "view" / f"{name}.png")
        # The overlay pixel for pixel on the image, the legend under it (issue 31 item 7).
        np.testing.assert_array_equal(written[:30, :40], overlay(rgb, label, ontology=OFFROAD6))
        assert written.shape[0] > 30 and written.shape[1] == MIN_LEGEND_WIDTH
        legend = written[30:]
        for colour in OFFROAD6.colors:  # a swatch of every class colour
            assert (legend == colour).all(axis=-1).sum() >= 100, colour
    sheet = read_rgb(tmp_path / "view" / "contact_sheet.png")
    assert sheet.shape[1] == 2 * 320 and sheet.shape[0] > 2 * 240  # 2x2 grid plus legend


def test_show_bad_input(tmp_path, cli):
    make_dataset(tmp_path / "data", count=1)
    assert_one_line_error(
        cli("show", tmp_path / "data", "--out", tmp_path / "v", "--n", "0"), "--n"
    )
    assert_one_line_error(cli("show", tmp_path / "nope", "--out", tmp_path / "v"), "nope")
    (tmp_path / "v").mkdir()
    assert_one_line_error(cli("show", tmp_path / "data", "--out", tmp_path / "v"), "exists")
    write_rgb(tmp_path / "data" / "images" / "s0.png", np.zeros((8, 8, 3), np.uint8))
    result = cli("show", tmp_path / "data", "--out", tmp_path / "w")
    assert_one_line_error(result, "s0.png", "40x30", "8x8")
    assert not (tmp_path / "w").exists()
