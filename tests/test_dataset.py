"""The dataset folder reader / writer and the atomic-write helpers."""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.core.atomic import atomic_directory, atomic_path, atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter, amend_dataset, read_dataset
from fewshot_seg.formats.images import write_rgb


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def test_atomic_path_replaces_only_on_success(tmp_path):
    dst = tmp_path / "a.txt"
    atomic_write_text(dst, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(dst) as tmp:
            assert tmp.suffix == ".txt" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert dst.read_text() == "old" and leftovers(tmp_path) == []
    with atomic_path(dst) as tmp:
        tmp.write_text("new")
    assert dst.read_text() == "new" and leftovers(tmp_path) == []


def test_atomic_directory_refuses_existing_and_overwrites_on_request(tmp_path):
    dst = tmp_path / "d"
    with atomic_directory(dst) as tmp:
        (tmp / "f").write_text("1")
    with pytest.raises(FewshotError, match="already exists"):
        with atomic_directory(dst):
            pass
    with pytest.raises(ValueError):
        with atomic_directory(dst, overwrite=True) as tmp:
            (tmp / "f").write_text("2")
            raise ValueError
    assert (dst / "f").read_text() == "1" and leftovers(tmp_path) == []
    with atomic_directory(dst, overwrite=True) as tmp:
        (tmp / "f").write_text("2")
    assert (dst / "f").read_text() == "2" and leftovers(tmp_path) == []


def make(root, ids=("a", "b"), split="train"):
    with DatasetWriter(root, DatasetInfo("toy", "offroad6", source="test", biome="desert")) as w:
        for i in ids:
            write_rgb(w.root / f"images/{i}.png", np.zeros((4, 5, 3), np.uint8))
            w.add(
                id=i,
                image=f"images/{i}.png",
                label=w.write_label(i, np.full((4, 5), 2, np.uint8)),
                split=split,
            )
    return root


def test_writer_and_reader_round_trip(tmp_path):
    dataset = read_dataset(make(tmp_path / "ds"))
    assert dataset.info.biome == "desert" and dataset.ontology.name == "offroad6"
    assert [s.id for s in dataset.samples()] == ["a", "b"]
    sample = dataset.samples("train")[0]
    assert sample.biome == "desert"  # the default biome fills the column
    np.testing.assert_array_equal(dataset.read_label(sample), np.full((4, 5), 2))
    assert list(dataset.manifest.columns) == [
        "id", "image", "label", "biome", "source", "split", "source_label",
    ]  # fmt: skip


def test_writer_leaves_nothing_on_failure(tmp_path):
    with pytest.raises(FewshotError, match="duplicate sample ids: a"):
        make(tmp_path / "ds", ids=("a", "a"))
    with pytest.raises(FewshotError, match="unknown split"):
        make(tmp_path / "ds", split="holdout")
    with pytest.raises(FewshotError, match="not a plain file name"):
        make(tmp_path / "ds", ids=("../evil",))
    assert list(tmp_path.iterdir()) == []


def test_reader_validates(tmp_path):
    root = make(tmp_path / "ds")
    manifest = root / "manifest.csv"
    text = manifest.read_text()
    (root / "labels" / "b.png").unlink()
    with pytest.raises(FewshotError, match="b.png: no such file"):
        read_dataset(root)
    manifest.write_text(text.replace("b,images", "a,images"))
    with pytest.raises(FewshotError, match="duplicate ids"):
        read_dataset(root)
    manifest.write_text("id,image\na,images/a.png\n")
    with pytest.raises(FewshotError, match="missing columns"):
        read_dataset(root)
    (root / "dataset.yaml").write_text("ontology: [unclosed\n")
    with pytest.raises(FewshotError, match="dataset.yaml: malformed YAML"):
        read_dataset(root)
    (root / "dataset.yaml").write_text("ontology: klingon\n")
    with pytest.raises(FewshotError, match="no such ontologies config"):
        read_dataset(root)


def test_label_values_outside_the_ontology_are_refused(tmp_path):
    from fewshot_seg.formats.images import write_label

    root = make(tmp_path / "ds")
    write_label(root / "labels" / "a.png", np.full((4, 5), 6, np.uint8))
    dataset = read_dataset(root)
    with pytest.raises(FewshotError, match="a.png: label values 6"):
        dataset.read_label(dataset.samples()[0])


def test_read_pair_refuses_a_label_of_another_size(tmp_path):
    root = make(tmp_path / "ds")
    dataset = read_dataset(root)
    rgb, label = dataset.read_pair(dataset.samples()[0])
    assert rgb.shape == (4, 5, 3) and label.shape == (4, 5)
    write_rgb(root / "images" / "b.png", np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(FewshotError, match=r"b.png: label is 5x4, its image 6x4"):
        dataset.read_pair(dataset.samples()[1])


def test_amend_dataset_renames_adds_provenance_and_source_labels(tmp_path):
    root = make(tmp_path / "d")
    amend_dataset(root, name="renamed", extra={"frames": {"log": "L"}}, source_labels=["x", "y"])
    dataset = read_dataset(root)
    assert dataset.info.name == "renamed" and dataset.info.extra == {"frames": {"log": "L"}}
    assert (dataset.info.source, dataset.info.biome) == ("test", "desert")  # the rest kept
    assert dataset.manifest["source_label"].tolist() == ["x", "y"]
    before = (root / "manifest.csv").read_bytes()
    with pytest.raises(FewshotError, match="1 source labels for 2 samples"):
        amend_dataset(root, source_labels=["x"])
    assert (root / "manifest.csv").read_bytes() == before
