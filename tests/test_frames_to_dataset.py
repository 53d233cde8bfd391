"""Camera labels in the log folder and the labeller of a drive.

`fewshot synth log --labels` and `fewshot synth frames-to-dataset`: the whole chain synth log
-> select -> dataset -> train -> eval at toy size, the labels equal to fewshot_seg's own
sparsify and remap of the log's label PNGs, and bad input.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.ontology import IGNORE_INDEX, load_remap
from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import read_label, write_label
from fewshot_seg.formats.logs.folder import LogFolder
from fewshot_seg.labels.sparsify import SparsifyOptions, sparsify_sample

TOY = ("--size", "48x32", "--rate", "1", "--azimuth-steps", "64")


@pytest.fixture(scope="module")
def labelled_log(tmp_path_factory) -> Path:
    """A short drive in chaparral (20 frames, 48x32) with camera labels."""
    out = tmp_path_factory.mktemp("drive") / "log"
    result = run_cli(
        "synth", "log", out, "--scenario", "drive", "--biome", "chaparral", "--labels", *TOY
    )
    assert result.code == 0, result.stderr
    return out


def _expected_sparse6(log: Path, stamp: int, options: SparsifyOptions) -> np.ndarray:
    """The project's own sparsify of the log's ours10 label, remapped to offroad6."""
    dense = read_label(log / "labels" / "front" / f"{stamp}.png")
    return load_remap("ours10").apply(sparsify_sample(dense, f"front_{stamp}", options))


@pytest.mark.slow
def test_synth_log_labels_are_the_frames_ground_truth(labelled_log, tmp_path):
    log = LogFolder(labelled_log)
    assert log.calibration.camera_labels.to_dict() == {"ontology": "ours10", "remap": "ours10"}
    assert log.camera_labels_ontology == "ours10"
    labels = log.camera_labels["front"]
    assert np.array_equal(labels.stamps, log.cameras["front"].stamps) and len(labels) == 20
    for stamp in labels.stamps[::7]:
        label = read_label(log.camera_label_path("front", int(stamp)))
        assert np.array_equal(label, read_label(labelled_log / "gt/front" / f"{stamp}.png"))
        assert label.shape == (32, 48) and label.max() < 10  # dense, ours10
    # Without --labels: no labels folder and no declaration.
    bare = tmp_path / "bare"
    assert (
        run_cli("synth", "log", bare, "--scenario", "drive", "--biome", "chaparral", *TOY).code == 0
    )
    assert not (bare / "labels").exists() and LogFolder(bare).calibration.camera_labels is None
    assert "camera_labels" not in yaml.safe_load((bare / "log.yaml").read_text())


@pytest.mark.slow
def test_one_biome_survey_with_labels(tmp_path):
    out = tmp_path / "survey"
    result = run_cli(
        "synth", "log", out, "--scenario", "survey", "--biome", "chaparral", "--labels", *TOY
    )
    assert result.code == 0, result.stderr
    meta = yaml.safe_load((out / "scenario.yaml").read_text())
    assert [s["biome"] for s in meta["segments"]] == ["chaparral"] * 3
    assert not any(s["novel"] for s in meta["segments"])
    assert meta["novel_segment"] is None and meta["novel_biome"] is None
    assert len(meta["reverses"]) == 2 and len(meta["interventions"]) == 1
    log = LogFolder(out)
    # The labels moved with their segment's stamps, frame for frame.
    assert np.array_equal(log.camera_labels["front"].stamps, log.cameras["front"].stamps)
    for stamp in log.cameras["front"].stamps[::25]:
        assert np.array_equal(
            read_label(out / "labels/front" / f"{stamp}.png"),
            read_label(out / "gt/front" / f"{stamp}.png"),
        )


@pytest.mark.slow
def test_chain_synth_log_select_dataset_train_eval(labelled_log, tmp_path):
    """The acceptance chain at toy size.

    The dataset holds exactly the picked frames, with the log's ground truth after sparsify's
    rules, and trains and evaluates.
    """
    seen = tmp_path / "seen"
    result = run_cli(
        "synth",
        "dataset",
        seen,
        "--biome",
        "mojave",
        "--images",
        "10",
        "--size",
        "48x32",
        "--workers",
        "1",
    )
    assert result.code == 0, result.stderr
    tiny = (
        "--set",
        "augment.scale=[48,32]",
        "--set",
        "augment.crop=[32,32]",
        "--set",
        "device=cpu",
    )
    result = run_cli(
        "train", "tiny", "--data", seen / "sparse6", "--out", tmp_path / "zero", "--epochs", "1",
        *tiny,
    )  # fmt: skip
    assert result.code == 0, result.stderr
    checkpoint = tmp_path / "zero" / "checkpoints" / "last.safetensors"
    picks = tmp_path / "picks"
    result = run_cli(
        "select", labelled_log, "--checkpoint", checkpoint, "--out", picks, "--budget", "5",
        "--min-gap", "2", "--against", seen / "sparse6",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    stamps = pd.read_csv(picks / "selection.csv")["stamp_ns"].astype(np.int64).tolist()
    assert len(stamps) == 5
    data = tmp_path / "picked"
    result = run_cli(
        "synth", "frames-to-dataset", labelled_log, data, "--frames", picks, "--seed", "3",
        "--workers", "1",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert result.stdout.startswith(f"wrote {data} (5 frames, sparse")
    dataset = read_dataset(data)
    assert dataset.info.ontology == "offroad6"
    samples = dataset.samples()
    assert [s.id for s in samples] == [f"front_{s}" for s in stamps]  # exactly the picks
    # Its provenance: the log, the camera and the rules, and each label's frame of the log.
    assert dataset.info.name == "picked"
    assert dataset.info.extra["frames"]["log"] == str(labelled_log)
    assert dataset.info.extra["frames"]["labels"]["sparsify"]["seed"] == 3
    assert dataset.manifest["source_label"].tolist() == [f"labels/front/{s}.png" for s in stamps]
    options = SparsifyOptions(seed=3)
    labelled = 0
    for sample, stamp in zip(samples, stamps, strict=True):
        assert sample.split == "train" and sample.biome == "chaparral"
        assert (
            sample.image.read_bytes() == (labelled_log / f"camera/front/{stamp}.png").read_bytes()
        )
        label = read_label(sample.label)
        assert np.array_equal(label, _expected_sparse6(labelled_log, stamp, options))
        labelled += int((label != IGNORE_INDEX).sum())
    # Sparse by the paper's rule: well under 30% of the pixels, but not nothing.
    assert 0 < labelled <= 0.30 * 5 * 48 * 32
    # Another sparsify seed labels other pixels: the seed reaches the rules.
    other = _expected_sparse6(labelled_log, stamps[0], SparsifyOptions(seed=4))
    assert not np.array_equal(other, read_label(samples[0].label))
    # The held-out set: every frame, dense, test split.
    test = tmp_path / "test"
    result = run_cli(
        "synth", "frames-to-dataset", labelled_log, test, "--dense", "--split", "test",
        "--workers", "1",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    test_samples = read_dataset(test).samples("test")
    assert len(test_samples) == 20
    first = test_samples[0]
    raw = read_label(labelled_log / "labels/front" / f"{first.id.split('_')[1]}.png")
    assert np.array_equal(read_label(first.label), load_remap("ours10").apply(raw))
    # Train on the out-of-biome set plus the picks, evaluate on the held-out frames.
    result = run_cli(
        "train", "tiny", "--data", seen / "sparse6", "--in-biome", data, "--shots", "5",
        "--out", tmp_path / "few", "--epochs", "1", *tiny,
    )  # fmt: skip
    assert result.code == 0, result.stderr
    composition = pd.read_csv(tmp_path / "few" / "composition.csv", dtype=str)
    in_biome = composition[composition["image"].str.contains("/picked/")]
    assert len(in_biome) == 5
    result = run_cli(
        "eval", tmp_path / "few" / "checkpoints" / "last.safetensors", test,
        "--out", tmp_path / "eval", "--samples", "0",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["pixels"] == 20 * 48 * 32  # every pixel of every frame is labelled


def test_frames_to_dataset_bad_input(labelled_log, tmp_path):
    out = tmp_path / "out"
    stamps = LogFolder(labelled_log).cameras["front"].stamps
    missing = tmp_path / "missing.csv"
    missing.write_text(f"stamp_ns\n{int(stamps[0])}\n{int(stamps[-1]) + 1}\n")
    result = run_cli("synth", "frames-to-dataset", labelled_log, out, "--frames", missing)
    assert_one_line_error(result, "camera/front", str(int(stamps[-1]) + 1))
    twice = tmp_path / "twice.csv"
    twice.write_text(f"stamp_ns\n{int(stamps[1])}\n{int(stamps[1])}\n")
    result = run_cli("synth", "frames-to-dataset", labelled_log, out, "--frames", twice)
    assert_one_line_error(result, "twice.csv", "twice")
    picks = tmp_path / "picks"  # a select folder whose select.yaml is not YAML
    picks.mkdir()
    (picks / "selection.csv").write_text(f"stamp_ns\n{int(stamps[1])}\n")
    (picks / "select.yaml").write_text("camera: [front\n")
    result = run_cli("synth", "frames-to-dataset", labelled_log, out, "--frames", picks)
    assert_one_line_error(result, "select.yaml", "malformed YAML")
    bad = tmp_path / "bad.csv"
    bad.write_text("stamp_ns\n12x\n")
    assert_one_line_error(
        run_cli("synth", "frames-to-dataset", labelled_log, out, "--frames", bad), "bad.csv", "12x"
    )
    assert_one_line_error(
        run_cli("synth", "frames-to-dataset", labelled_log, out, "--split", "dev"), "--split"
    )
    assert_one_line_error(
        run_cli("synth", "frames-to-dataset", labelled_log, out, "--max-labeled", "2"),
        "max",
    )
    # A log whose frames have no labels: the error names the label file that is missing.
    unlabelled = tmp_path / "unlabelled"
    assert run_cli("synth", "log", unlabelled, "--biome", "chaparral", *TOY).code == 0
    result = run_cli("synth", "frames-to-dataset", unlabelled, out)
    assert_one_line_error(result, f"labels/front/{int(stamps[0])}.png", "no such label")
    # A label of another size than its frame, or with a value that is no class.
    broken = tmp_path / "broken"
    shutil.copytree(labelled_log, broken)
    first = broken / "labels" / "front" / f"{int(stamps[0])}.png"
    write_label(first, np.zeros((8, 8), np.uint8))
    assert_one_line_error(run_cli("synth", "frames-to-dataset", broken, out), first.name, "8x8")
    write_label(first, np.full((32, 48), 10, np.uint8))
    assert_one_line_error(
        run_cli("synth", "frames-to-dataset", broken, out, "--dense"), first.name, "values 10"
    )
    shutil.rmtree(broken)
    # labels/ of a camera the log does not have.
    (unlabelled / "labels" / "rear").mkdir(parents=True)
    assert_one_line_error(run_cli("synth", "frames-to-dataset", unlabelled, out), "rear")
    # An output inside the log is refused before anything is written.
    assert run_cli("synth", "frames-to-dataset", labelled_log, labelled_log / "ds").code == 2
    assert not out.exists() and not (labelled_log / "ds").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "bad.csv", "missing.csv", "picks", "twice.csv", "unlabelled",
    ]  # fmt: skip


@pytest.mark.slow
def test_sparsify_sample_is_what_fewshot_sparsify_writes(tmp_path):
    """The seeding contract the labeller test relies on.

    One sample's sparse label does not depend on the other samples of the dataset.
    """
    from tests.support.evaluate import make_dataset

    make_dataset(tmp_path / "dense", count=3, split="train", seed=5)
    assert run_cli("sparsify", tmp_path / "dense", tmp_path / "sparse", "--seed", "9").code == 0
    dense = read_dataset(tmp_path / "dense")
    sparse = {s.id: s for s in read_dataset(tmp_path / "sparse").samples()}
    for sample in dense.samples():
        expected = sparsify_sample(read_label(sample.label), sample.id, SparsifyOptions(seed=9))
        assert np.array_equal(read_label(sparse[sample.id].label), expected)


def test_log_writer_camera_labels_in_the_logs_own_ontology(labelled_log, tmp_path):
    """A log written by LogWriter with offroad6 camera labels and no camera_labels entry.

    The reader finds them, and frames-to-dataset sparsifies them with no remap.
    """
    from fewshot_seg.formats.logs import LogWriter

    src = LogFolder(labelled_log)
    stamps = [int(s) for s in src.cameras["front"].stamps[:3]]
    labels = {}
    with LogWriter(tmp_path / "log") as writer:
        writer.calibration = dataclasses.replace(src.calibration, camera_labels=None)
        for stamp, xyz, q in zip(
            src.poses.stamps, src.poses.translations, src.poses.quaternions, strict=True
        ):
            writer.add_pose(int(stamp), xyz, q)
        for stamp in stamps:
            writer.write_scan("velodyne", stamp, np.zeros((1, 4), np.float32))
            writer.write_image_bytes(
                "front",
                stamp,
                (labelled_log / f"camera/front/{stamp}.png").read_bytes(),
                suffix=".png",
            )
            dense = read_label(src.camera_label_path("front", stamp))
            labels[stamp] = load_remap("ours10").apply(dense)  # offroad6
            writer.write_camera_label("front", stamp, labels[stamp])
    log = LogFolder(tmp_path / "log")
    assert log.calibration.camera_labels is None and log.camera_labels_ontology == "offroad6"
    assert log.camera_labels["front"].stamps.tolist() == stamps
    frames = tmp_path / "frames.csv"
    frames.write_text(f"stamp_ns,note\n{stamps[2]},last\n{stamps[0]},first\n")
    result = run_cli(
        "synth", "frames-to-dataset", tmp_path / "log", tmp_path / "ds", "--frames", frames,
        "--workers", "1", "--seed", "1",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    samples = read_dataset(tmp_path / "ds").samples()
    assert [s.id for s in samples] == [f"front_{stamps[2]}", f"front_{stamps[0]}"]
    for sample, stamp in zip(samples, (stamps[2], stamps[0]), strict=True):
        expected = sparsify_sample(labels[stamp], sample.id, SparsifyOptions(seed=1))
        assert np.array_equal(read_label(sample.label), expected)
        assert sample.biome == ""  # no scenario.yaml: the log says nothing of its biome
