"""`fewshot remap` on generated sources and on the real YCOR / RELLIS-3D files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, tree_digest
from PIL import Image

from fewshot_seg.formats.dataset import read_dataset
from tests.support.remap_tables import (
    RELLIS_LUT,
    RELLIS_TABLE,
    YAMAHA_LUT,
    palette_indices,
    table_lut,
)
from tests.support.toy import write_toy_yamaha


def no_leftovers(dst: Path) -> bool:
    """Neither the destination nor a temporary sibling of it exists."""
    return not dst.exists() and not list(dst.parent.glob(f".{dst.name}.tmp-*"))


@pytest.fixture
def toy_source(tmp_path) -> Path:
    return write_toy_yamaha(tmp_path / "yamaha_v0", train=5, valid=3, size=(64, 48), seed=1)


def test_remap_yamaha_generated_is_the_table_and_keeps_splits(cli, toy_source, tmp_path):
    before = tree_digest(toy_source)
    dst = tmp_path / "out"
    result = cli("remap", "yamaha", toy_source, dst, "--workers", "2")
    assert result.code == 0, result.stderr
    dataset = read_dataset(dst)
    assert dataset.info.ontology == "offroad6"
    assert len(dataset) == 8
    assert sorted(dataset.manifest["split"].value_counts().items()) == [("test", 3), ("train", 5)]
    for sample in dataset.samples():
        raw = palette_indices(toy_source / sample.source_label)
        np.testing.assert_array_equal(dataset.read_label(sample), YAMAHA_LUT[raw])
        # Images are copied byte for byte when nothing is cropped or resized.
        source_image = toy_source / Path(sample.source_label).parent / "rgb.jpg"
        assert sample.image.read_bytes() == source_image.read_bytes()
    assert tree_digest(toy_source) == before, "the source was modified"


@pytest.mark.slow
def test_rgb_resaved_labels_are_matched_by_exact_colour(cli, toy_source, tmp_path):
    expected = {}
    for path in toy_source.rglob("labels.png"):
        expected[path.parent.name] = YAMAHA_LUT[palette_indices(path)]
        Image.open(path).convert("RGB").save(path)
    dst = tmp_path / "out"
    assert cli("remap", "yamaha", toy_source, dst).code == 0
    dataset = read_dataset(dst)
    assert len(dataset) == len(expected) == 8  # every resaved label is compared below
    for sample in dataset.samples():
        np.testing.assert_array_equal(
            dataset.read_label(sample), expected[Path(sample.source_label).parent.name]
        )


@pytest.mark.slow
def test_crop_resize_sample_and_protocol(cli, toy_source, tmp_path):
    result = cli(
        "remap", "yamaha", toy_source, tmp_path / "a",
        "--crop-bottom", "8", "--resize", "32x20", "--sample", "4", "--seed", "3",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    dataset = read_dataset(tmp_path / "a")
    assert len(dataset) == 4
    for sample in dataset.samples():
        assert dataset.read_label(sample).shape == (20, 32)
        assert np.asarray(Image.open(sample.image)).shape == (20, 32, 3)
    # The same seed draws the same subset; another seed another one.
    assert (
        cli("remap", "yamaha", toy_source, tmp_path / "b", "--sample", "4", "--seed", "3").code == 0
    )
    assert (
        cli("remap", "yamaha", toy_source, tmp_path / "c", "--sample", "4", "--seed", "4").code == 0
    )
    ids = {k: list(read_dataset(tmp_path / k).manifest["id"]) for k in "abc"}
    assert ids["a"] == ids["b"] != ids["c"]
    assert cli("remap", "yamaha", toy_source, tmp_path / "t", "--protocol", "paper-test").code == 0
    test_set = read_dataset(tmp_path / "t")
    assert set(test_set.manifest["split"]) == {"test"} and len(test_set) == 3
    assert test_set.read_label(test_set.samples()[0]).shape == (48 - 32, 64)


def test_unknown_raw_id_names_file_and_value(cli, toy_source, tmp_path):
    victim = toy_source / "train" / "iid000002" / "labels.png"
    im = Image.open(victim)
    values = np.asarray(im).copy()
    values[:3, :3] = 12
    bad = Image.fromarray(values, mode="P")
    bad.putpalette(im.getpalette())
    bad.save(victim)
    dst = tmp_path / "out"
    result = cli("remap", "yamaha", toy_source, dst)
    assert_one_line_error(result, "iid000002/labels.png", "12")
    assert no_leftovers(dst)


@pytest.mark.slow
def test_empty_source_and_corrupt_png_and_size_mismatch(cli, toy_source, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = cli("remap", "yamaha", empty, tmp_path / "o1")
    assert_one_line_error(result, str(empty), "empty source")
    assert no_leftovers(tmp_path / "o1")

    corrupt = toy_source / "valid" / "iid000006" / "labels.png"
    good = corrupt.read_bytes()
    corrupt.write_bytes(good[: len(good) // 2])
    result = cli("remap", "yamaha", toy_source, tmp_path / "o2")
    assert_one_line_error(result, "iid000006/labels.png")
    assert no_leftovers(tmp_path / "o2")
    corrupt.write_bytes(b"not a png at all")
    assert_one_line_error(cli("remap", "yamaha", toy_source, tmp_path / "o3"), "iid000006")
    corrupt.write_bytes(good)

    image = toy_source / "train" / "iid000001" / "rgb.jpg"
    Image.open(image).resize((10, 10)).save(image)
    result = cli("remap", "yamaha", toy_source, tmp_path / "o4")
    assert_one_line_error(result, "iid000001/rgb.jpg", "10x10")
    assert no_leftovers(tmp_path / "o4")


def test_existing_destination_is_not_touched(cli, toy_source, tmp_path):
    dst = tmp_path / "out"
    dst.mkdir()
    (dst / "keep.txt").write_text("mine")
    assert_one_line_error(cli("remap", "yamaha", toy_source, dst), "already exists")
    assert (dst / "keep.txt").read_text() == "mine"
    assert cli("remap", "yamaha", toy_source, dst, "--overwrite").code == 0
    assert not (dst / "keep.txt").exists() and (dst / "manifest.csv").is_file()


def test_bad_options_are_one_line_errors(cli, toy_source, tmp_path):
    assert_one_line_error(
        cli("remap", "yamaha", toy_source, tmp_path / "o", "--resize", "9"), "--resize"
    )
    assert_one_line_error(cli("remap", "nope", toy_source, tmp_path / "o"), "nope.yaml")
    assert_one_line_error(
        cli("remap", "yamaha", toy_source, tmp_path / "o", "--protocol", "x"), "no protocol"
    )
    assert_one_line_error(
        cli("remap", "yamaha", toy_source, tmp_path / "o", "--crop-bottom", "48"), "removes all"
    )
    assert no_leftovers(tmp_path / "o")


@pytest.mark.slow
def test_remap_ours10_dataset_folder(cli, tmp_path):
    from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
    from fewshot_seg.formats.images import write_rgb
    from tests.support.remap_tables import OURS10_TABLE

    rng = np.random.default_rng(0)
    src = tmp_path / "ours"
    labels = {}
    with DatasetWriter(src, DatasetInfo("ours", "ours10", biome="desert")) as writer:
        for i in range(3):
            label = rng.integers(0, 10, size=(12, 16)).astype(np.uint8)
            label[0, :4] = 255
            labels[f"s{i}"] = label
            write_rgb(writer.root / f"images/s{i}.png", np.zeros((12, 16, 3), np.uint8))
            writer.add(
                id=f"s{i}",
                image=f"images/s{i}.png",
                label=writer.write_label(f"s{i}", label),
                split="train",
            )
    assert cli("remap", "ours10", src, tmp_path / "six").code == 0
    six = read_dataset(tmp_path / "six")
    assert six.info.biome == "desert"  # dataset.yaml inherits the source folder's biome
    lut = table_lut(OURS10_TABLE)
    for sample in six.samples():
        np.testing.assert_array_equal(six.read_label(sample), lut[labels[sample.id]])
        assert sample.source_label == f"labels/{sample.id}.png"
        assert sample.biome == "desert" and sample.split == "train"
    # A dataset in another ontology is refused.
    assert_one_line_error(
        cli("remap", "ours10", tmp_path / "six", tmp_path / "x"), "ontology is offroad6"
    )


# --- the real data (skipped when ../shared is absent) -------------------------------------


@pytest.mark.slow
def test_real_ycor_train_is_the_table(ycor_remapped):
    root, dst = ycor_remapped
    dataset = read_dataset(dst)
    assert len(dataset) == 931 and set(dataset.manifest["split"]) == {"train"}
    for sample in dataset.samples()[::7]:
        raw = palette_indices(root / sample.source_label)
        np.testing.assert_array_equal(dataset.read_label(sample), YAMAHA_LUT[raw])


@pytest.mark.slow
def test_real_ycor_paper_test_protocol(cli, ycor_root, tmp_path):
    dst = tmp_path / "test"
    assert cli("remap", "yamaha", ycor_root, dst, "--protocol", "paper-test").code == 0
    dataset = read_dataset(dst)
    assert len(dataset) == 145 and set(dataset.manifest["split"]) == {"test"}
    for sample in dataset.samples()[::12]:
        label = dataset.read_label(sample)
        image = np.asarray(Image.open(sample.image))
        assert label.shape == (512, 1024) and image.shape == (512, 1024, 3)
        raw = palette_indices(ycor_root / sample.source_label)[:512]
        np.testing.assert_array_equal(label, YAMAHA_LUT[raw])


@pytest.mark.slow
def test_real_rellis_example_exact_and_resized(cli, rellis_example, tmp_path):
    assert cli("remap", "rellis", rellis_example, tmp_path / "full").code == 0
    full = read_dataset(tmp_path / "full")
    assert len(full) == 4
    for sample in full.samples():
        raw = np.asarray(Image.open(rellis_example / sample.source_label))
        np.testing.assert_array_equal(full.read_label(sample), RELLIS_LUT[raw])
    result = cli("remap", "rellis", rellis_example, tmp_path / "small", "--resize", "960x600")
    assert result.code == 0, result.stderr
    small = read_dataset(tmp_path / "small")
    for sample in small.samples():
        label = small.read_label(sample)
        assert label.shape == (600, 960)
        remapped = Image.fromarray(
            full.read_label(next(s for s in full.samples() if s.id == sample.id))
        )
        reference = np.asarray(remapped.resize((960, 600), Image.NEAREST))
        assert (label == reference).mean() >= 0.98


@pytest.mark.slow
def test_real_rellis_split_list(cli, rellis_example, tmp_path):
    frames = sorted(p.stem for p in (rellis_example / "pylon_camera_node").glob("*.jpg"))[:2]
    listing = tmp_path / "test.lst"
    listing.write_text(
        "".join(f"pylon_camera_node/{f}.jpg pylon_camera_node_label_id/{f}.png\n" for f in frames)
    )
    assert cli("remap", "rellis", rellis_example, tmp_path / "o", "--list", listing).code == 0
    dataset = read_dataset(tmp_path / "o")
    assert list(dataset.manifest["id"]) == frames
    assert set(dataset.manifest["split"]) == {"test"}


@pytest.mark.slow
def test_rellis_release_layout_generated(cli, tmp_path):
    """The release layout Rellis-3D/<seq>/pylon_camera_node{,_label_id}/ with 8-bit id PNGs.

    Ids are frame stems, unique across sequences.
    """
    rng = np.random.default_rng(2)
    root = tmp_path / "Rellis-3D"
    ids = np.array(sorted(RELLIS_TABLE))
    expected = {}
    for seq in ("00000", "00003"):
        for frame in range(2):
            stem = f"frame{frame:06d}-158162{seq[-1]}{frame}_000"
            (root / seq / "pylon_camera_node").mkdir(parents=True, exist_ok=True)
            (root / seq / "pylon_camera_node_label_id").mkdir(exist_ok=True)
            raw = ids[rng.integers(0, len(ids), size=(30, 40))].astype(np.uint8)
            Image.fromarray(raw, mode="L").save(
                root / seq / "pylon_camera_node_label_id" / f"{stem}.png"
            )
            Image.fromarray(np.zeros((30, 40, 3), np.uint8)).save(
                root / seq / "pylon_camera_node" / f"{stem}.jpg"
            )
            expected[stem] = RELLIS_LUT[raw]
    result = cli("remap", "rellis", root, tmp_path / "out", "--protocol", "paper-test")
    assert result.code == 0, result.stderr
    dataset = read_dataset(tmp_path / "out")
    assert sorted(dataset.manifest["id"]) == sorted(expected)
    for sample in dataset.samples():
        label = dataset.read_label(sample)
        assert label.shape == (600, 960)
        reference = np.asarray(
            Image.fromarray(expected[sample.id]).resize((960, 600), Image.NEAREST)
        )
        assert (label == reference).mean() >= 0.98
        assert sample.source_label.startswith(("00000/", "00003/"))


@pytest.mark.slow
def test_spaces_and_accents_in_source_names_give_plain_ids(cli, toy_source, tmp_path):
    """Issue 18: a release folder named 'iid000001 Sète' was refused ('not a plain file name').

    The id is made plain and the manifest keeps the original name in source_label.
    """
    folder = next((toy_source / "train").iterdir())
    renamed = folder.with_name(f"{folder.name} Sète été")
    folder.rename(renamed)
    dst = tmp_path / "out"
    result = cli("remap", "yamaha", toy_source, dst)
    assert result.code == 0, result.stderr
    dataset = read_dataset(dst)
    row = dataset.manifest[dataset.manifest["source_label"].str.contains("Sète")]
    assert list(row["id"]) == [f"train_{folder.name}_Sete_ete"]
    assert list(row["source_label"]) == [f"train/{renamed.name}/labels.png"]
    sample = next(s for s in dataset.samples() if s.id == row["id"].iloc[0])
    raw = palette_indices(renamed / "labels.png")
    np.testing.assert_array_equal(dataset.read_label(sample), YAMAHA_LUT[raw])
