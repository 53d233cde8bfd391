"""`fewshot stats`: the composition table against counts made independently in the test."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import assert_one_line_error
from PIL import Image

from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb
from tests.support.remap_tables import YAMAHA_LUT, palette_indices

CLASSES = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]


def write_dataset(root, labels: dict[str, tuple[np.ndarray, str]], ontology="offroad6"):
    with DatasetWriter(root, DatasetInfo(root.name, ontology, source=root.name)) as writer:
        for sample_id, (label, biome) in labels.items():
            write_rgb(
                writer.root / f"images/{sample_id}.png", np.zeros(label.shape + (3,), np.uint8)
            )
            writer.add(
                id=sample_id,
                image=f"images/{sample_id}.png",
                label=writer.write_label(sample_id, label),
                biome=biome,
                split="train",
            )
    return root


def test_hand_computed_composition(cli, tmp_path):
    # desert: 2 images of 10 pixels; 4 + 2 labelled (ground x3, obstacle x3). forest: 1 image,
    # 5 labelled of 10 (sky x5).
    a = np.array([[0, 0, 3, 3, 255], [255, 255, 255, 255, 255]], np.uint8)
    b = np.array([[0, 3, 255, 255, 255], [255, 255, 255, 255, 255]], np.uint8)
    c = np.array([[5, 5, 5, 5, 5], [255, 255, 255, 255, 255]], np.uint8)
    root = write_dataset(
        tmp_path / "d", {"a": (a, "desert"), "b": (b, "desert"), "c": (c, "forest")}
    )
    out = tmp_path / "table.csv"
    result = cli("stats", root, "--out", out)
    assert result.code == 0, result.stderr
    assert "desert" in result.stdout and "Total" in result.stdout
    table = pd.read_csv(out, index_col=0)
    assert list(table.index) == ["desert", "forest", "Total"]
    assert table.loc["desert", "images"] == 2 and table.loc["Total", "images"] == 3
    assert table.loc["desert", "labelled_pct"] == pytest.approx(30.0)
    assert table.loc["desert", "ground_pct"] == pytest.approx(50.0)
    assert table.loc["desert", "obstacle_pct"] == pytest.approx(50.0)
    assert table.loc["forest", "sky_pct"] == pytest.approx(100.0)
    assert table.loc["Total", "labelled_pct"] == pytest.approx(100 * 11 / 30)
    assert table.loc["Total", "sky_pct"] == pytest.approx(100 * 5 / 11)
    md = tmp_path / "table.md"
    assert cli("stats", root, "--by", "split", "--out", md).code == 0
    text = md.read_text()
    assert text.startswith("| split | images | labelled_pct |")
    assert "| train | 3 | 36.7 |" in text


def test_stats_errors(cli, tmp_path):
    good = write_dataset(tmp_path / "g", {"a": (np.zeros((2, 2), np.uint8), "x")})
    other = write_dataset(tmp_path / "o", {"a": (np.zeros((2, 2), np.uint8), "x")}, "ours10")
    assert_one_line_error(cli("stats", good, other), "ontology ours10 differs")
    assert_one_line_error(cli("stats", good, "--out", tmp_path / "t.txt"), "t.txt", ".md or .csv")
    assert_one_line_error(cli("stats", good, "--by", "colour"), "--by")
    assert_one_line_error(cli("stats", tmp_path / "missing"), "missing", "no such dataset")
    bad = good / "labels" / "a.png"
    Image.fromarray(np.full((2, 2), 7, np.uint8)).save(bad)
    assert_one_line_error(cli("stats", good), "a.png", "7")


@pytest.mark.slow
def test_real_ycor_train_shares(ycor_remapped, cli, tmp_path):
    """Per-class pixel shares of the remapped YCOR train split.

    Recounted from the raw palette PNGs with the test's own copy of the remap table.
    """
    root, dst = ycor_remapped
    counts = np.zeros(256, dtype=np.int64)
    pixels = 0
    for path in sorted((root / "train").glob("iid*/labels.png")):
        raw = palette_indices(path)
        counts += np.bincount(YAMAHA_LUT[raw].astype(np.int64).ravel() % 256, minlength=256)
        pixels += raw.size
    labelled = counts[:6].sum()
    out = tmp_path / "t.csv"
    assert cli("stats", dst, "--out", out).code == 0
    total = pd.read_csv(out, index_col=0).loc["Total"]
    assert total["images"] == 931
    assert total["labelled_pct"] == pytest.approx(100 * labelled / pixels, abs=1e-3)
    for index, name in enumerate(CLASSES):
        assert total[f"{name}_pct"] == pytest.approx(100 * counts[index] / labelled, abs=1e-3)


@pytest.mark.parametrize("name", ["a.png", "a.jpg"])
def test_a_jpeg_label_is_refused_whatever_its_extension(cli, tmp_path, name):
    """Issue 18 item 5.

    Values that stay in range (0 and 3 only) do not make a lossy JPEG a label: stats and eval
    both refuse it, naming JPEG.
    """
    from tests.support.evaluate import make_checkpoint

    label = np.zeros((32, 32), np.uint8)
    label[8:24, 8:24] = 3
    root = write_dataset(tmp_path / "d", {"a": (label, "desert")})
    manifest = root / "manifest.csv"
    manifest.write_text(manifest.read_text().replace("labels/a.png", f"labels/{name}"))
    (root / "labels" / "a.png").unlink()
    Image.fromarray(label).save(root / "labels" / name, format="JPEG", quality=90)
    decoded = np.asarray(Image.open(root / "labels" / name))
    assert decoded.max() < 6  # in range: only the signature tells it from a PNG
    assert_one_line_error(cli("stats", root), name, "JPEG", "not a lossless PNG")
    manifest.write_text(manifest.read_text().replace(",train,", ",test,"))
    checkpoint = make_checkpoint(tmp_path / "model.safetensors")
    result = cli("eval", checkpoint, root, "--out", tmp_path / "eval")
    assert_one_line_error(result, name, "JPEG")


def test_stats_refuses_a_label_of_another_size_than_its_image(cli, tmp_path):
    """Issue 18 item 5: stats checks label / image sizes as train and eval do."""
    root = write_dataset(tmp_path / "d", {"a": (np.zeros((4, 5), np.uint8), "x")})
    write_rgb(root / "images" / "a.png", np.zeros((4, 6, 3), np.uint8))
    assert_one_line_error(cli("stats", root), "a.png", "label is 5x4, its image 6x4")


def test_the_printed_table_fits_80_columns_uncut_with_ours10(cli, tmp_path):
    """Issue 18: ten classes used to be cut to 'gr…' at 80 columns.

    Short headers, a legend of the full names, and every value printed whole (the file keeps the
    full names).
    """
    rng = np.random.default_rng(0)
    labels = {f"s{i}": (rng.integers(0, 10, (6, 7)).astype(np.uint8), "desert") for i in range(3)}
    root = write_dataset(tmp_path / "d", labels, ontology="ours10")
    out = tmp_path / "table.csv"
    result = cli("stats", root, "--out", out)
    assert result.code == 0, result.stderr
    # The table and its legend; the last line names the file written, as long as its path.
    lines = [line for line in result.stdout.splitlines() if not line.startswith("wrote ")]
    assert max(len(line) for line in lines) <= 80, result.stdout
    assert "…" not in result.stdout
    assert "l.veg = lush_vegetation" in " ".join(lines)
    table = pd.read_csv(out, index_col=0)
    assert "lush_vegetation_pct" in table.columns
    total = next(line for line in lines if line.split()[:1] == ["Total"]).split()
    expected = [f"{v:.1f}" for v in table.loc["Total"].drop("images")]
    assert total == ["Total", "3", *expected]
