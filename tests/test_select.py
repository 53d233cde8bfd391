"""`fewshot select` end to end.

On a synthetic survey log whose truth is known (two reverses, an intervention, a forest segment
the desert-trained checkpoint never saw), the picks, the outputs, the pre-annotation round trip
through `fewshot ingest`, and bad input.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import SURVEY_BIOMES, assert_one_line_error, run_cli

from fewshot_seg.core.ontology import load_ontology

# Every test here uses `seen` (a checkpoint trained for it) and the survey log: the slow lane;
# the ranking's unit tests are tests/test_select_ranking.py.
pytestmark = pytest.mark.slow

WINDOW_S = 3.0  # configs/select/default.yaml: windows
SCAN_NS = 400_000_000  # the survey's 2.5 Hz
SECOND = 1_000_000_000


@pytest.fixture(scope="module")
def seen(tmp_path_factory) -> tuple[Path, Path]:
    """A dataset of the seen biome and a tiny checkpoint trained on it only."""
    root = tmp_path_factory.mktemp("seen")
    result = run_cli(
        "synth", "dataset", root / "synth", "--biome", SURVEY_BIOMES[0], "--images", "24",
        "--size", "128x96", "--no-sparse",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    data = root / "synth" / "dense6"
    result = run_cli(
        "train", "tiny", "--data", data, "--out", root / "run", "--epochs", "3",
        "--set", "augment.scale=[128,96]", "--set", "augment.crop=[64,64]",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    return data, root / "run" / "checkpoints" / "last.safetensors"


@pytest.fixture(scope="module")
def selection(survey_log, seen, tmp_path_factory) -> Path:
    data, checkpoint = seen
    out = tmp_path_factory.mktemp("select") / "sel"
    result = run_cli(
        "select", survey_log, "--checkpoint", checkpoint, "--out", out, "--budget", "10",
        "--against", data, "--min-gap", "2.0",
        # The signals' score (not the default batch rule): these tests check what each
        # signal finds; tests/test_select_coverage.py checks the batch rules.
        "--set", "method=score", "--set", "event_picks=false",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert result.stdout.startswith(f"wrote {out} (10 frames")
    return out


def _truth(survey_log: Path) -> dict:
    return yaml.safe_load((survey_log / "scenario.yaml").read_text())


def _kinds(stamps: np.ndarray, truth: dict) -> np.ndarray:
    """Per stamp: "reverse", "intervention", "novel" or "" (an ordinary frame)."""
    kinds = np.full(len(stamps), "", dtype=object)
    novel = truth["novel_segment"]
    kinds[(stamps >= novel["first_stamp_ns"]) & (stamps <= novel["last_stamp_ns"])] = "novel"
    for name, key in (("reverse", "reverses"), ("intervention", "interventions")):
        for event in _starts(truth, key):
            kinds[(stamps <= event) & (stamps >= event - WINDOW_S * SECOND)] = name
    return kinds


def _starts(truth: dict, key: str) -> list[int]:
    """Event stamps as the selection sees them.

    The survey lists the first stamp at which the vehicle has moved backwards; the selection's
    reverse starts where the backward motion starts, at the last stamp standing still, one scan
    earlier.
    """
    return [e - SCAN_NS if key == "reverses" else e for e in truth[key]]


def test_picks_are_frames_before_reverses_and_interventions_and_novel_frames(selection, survey_log):
    truth = _truth(survey_log)
    picks = pd.read_csv(selection / "selection.csv")
    stamps = picks["stamp_ns"].to_numpy(np.int64)
    kinds = _kinds(stamps, truth)
    assert (kinds != "").all(), picks[["stamp_ns", "reason", "why"]]
    # Every reverse has a pick from the seconds before it, and so does the intervention.
    for event in _starts(truth, "reverses") + _starts(truth, "interventions"):
        assert ((stamps <= event) & (stamps >= event - WINDOW_S * SECOND)).any(), event
    assert (kinds == "novel").sum() >= 2
    # The reason names what put each pick there.
    assert set(picks.loc[kinds == "novel", "reason"]) <= {"novelty", "uncertainty", "entropy",
                                                          "rarity"}  # fmt: skip
    # De-duplication: no two picks closer than --min-gap.
    assert np.diff(np.sort(stamps)).min() >= 2 * SECOND
    assert (picks["rank"] == np.arange(1, 11)).all()


def test_the_ranking_puts_events_and_the_novel_segment_first(selection, survey_log):
    truth = _truth(survey_log)
    table = pd.read_parquet(selection / "signals.parquet")
    stamps = table["stamp_ns"].astype("int64").to_numpy()
    kinds = _kinds(stamps, truth)
    assert len(table) == truth["scans"] and table["picked"].sum() == 10
    order = np.argsort(-table["score"].to_numpy(), kind="stable")
    top = kinds[order[: (kinds != "").sum()]]
    assert (top != "").mean() >= 0.9  # the best-scored frames are the known ones
    novel = kinds == "novel"
    # The checkpoint never saw a forest: every forest frame is more novel than any desert one.
    assert table["novelty"][novel].min() > table["novelty"][~novel].max()
    assert (table["reverse"][kinds == "reverse"] > 0).all()
    assert (table["reverse"][kinds == "novel"] == 0).all()


def test_no_two_picks_show_the_same_view(selection):
    # Backing out over its own track, the vehicle sees the way in again, frame for frame.
    images = sorted((selection / "images").glob("*.png"))
    assert len(images) == 10
    contents = {p.read_bytes() for p in images}
    assert len(contents) == 10


def test_outputs(selection, survey_log):
    picks = pd.read_csv(selection / "selection.csv")
    signals = ["reverse", "intervention", "uncertainty", "entropy", "rarity", "novelty"]
    columns = ["rank", "frame", "stamp_ns", *signals, "balanced_entropy", "score", "reason", "why"]
    assert list(picks.columns) == columns
    every = pd.read_parquet(selection / "signals.parquet")
    assert picks["score"].iloc[0] == pytest.approx(every["score"].max(), rel=1e-5)  # best first
    for frame in picks["frame"]:
        copied = selection / "images" / frame
        stamp = frame.split("_")[1].split(".")[0]
        original = survey_log / "camera" / "front" / f"{stamp}.png"
        assert copied.read_bytes() == original.read_bytes()  # copied byte for byte
        assert (selection / "images" / f"{Path(frame).stem}.json").is_file()
    meta = yaml.safe_load((selection / "select.yaml").read_text())
    assert meta["picked"] == 10 and meta["camera"] == "front"
    assert len(meta["reverses_ns"]) == 2 and len(meta["interventions_ns"]) == 1
    from fewshot_seg.formats.images import read_rgb

    preview = read_rgb(selection / "preview.png")
    assert preview.shape[1] == 5 * 256 and preview.shape[0] > 2 * 96 * 2  # 2 rows of 5
    from fewshot_seg.select.outputs import outline_legend

    # The legend of the outline colours closes the sheet: a swatch per class, and unsure.
    ontology = load_ontology("offroad6")
    legend = outline_legend(ontology, preview.shape[1])
    np.testing.assert_array_equal(preview[-legend.shape[0] :], legend)
    for colour in [*ontology.colors, (255, 0, 255)]:
        assert (legend == colour).all(-1).sum() >= 100, colour


def test_pre_annotations_come_back_through_ingest(selection, seen, tmp_path):
    """The CVAT XML and the LabelMe files give back the model's confident prediction."""
    import torch

    from fewshot_seg.evaluate.inference import Predictor
    from fewshot_seg.evaluate.predict import class_map
    from fewshot_seg.formats.dataset import read_dataset
    from fewshot_seg.formats.images import read_label, read_rgb
    from fewshot_seg.model import load_model

    _, checkpoint = seen
    predictor = Predictor(load_model(checkpoint))
    names = pd.read_csv(selection / "selection.csv")["frame"].tolist()
    # Both exports go through the ingest's own readers (the "validates against what the
    # CVAT ingest reads" item), then are compared with the prediction pixel by pixel.
    for fmt, export in (
        ("cvat-xml", selection / "annotations.xml"),
        ("labelme", selection / "images"),
    ):
        dst = tmp_path / fmt
        result = run_cli(
            "ingest", fmt, export, dst, "--images", selection / "images",
            "--ontology", "offroad6",
        )  # fmt: skip
        assert result.code == 0, result.stderr
        data = read_dataset(dst)
        by_name = {Path(s.image).name: s for s in data.samples()}
        agree, covered, confident, overlap, promised = 0, 0, 0, 0, 0
        agree_far, covered_far = 0, 0
        for name in names:
            rgb = read_rgb(selection / "images" / name)
            with torch.inference_mode():
                probs = predictor.probabilities(predictor.prepare(rgb)[None], rgb.shape[:2])[0]
            expected = class_map(probs, 0.5)
            got = read_label(Path(data.root) / by_name[name].label)
            mask = got != 255
            covered += int(mask.sum())
            agree += int((got[mask] == expected[mask]).sum())
            far = mask & _away_from_boundaries(expected, int(np.ceil(EPSILON_PX)) + 1)
            covered_far += int(far.sum())
            agree_far += int((got[far] == expected[far]).sum())
            kept, least = _large_regions(expected, MIN_AREA_PX, EPSILON_PX)
            confident += int(kept.sum())
            overlap += int((mask & kept).sum())
            promised += least
        assert confident > 0
        # Away from the prediction's class boundaries (farther than the simplification's
        # epsilon) every pre-annotated pixel is the model's class: measured 1.0, with 42 %
        # of the covered pixels there; 0.995 leaves room for a near-tie's pixel. Nearer the
        # boundaries the outlines move by up to epsilon_px, so there the share is not a
        # property of the export but of the regions' sizes (0.966-0.97 on these frames).
        assert covered_far > 0.2 * covered, (fmt, covered_far, covered)
        assert agree_far / covered_far >= 0.995, (fmt, agree_far / covered_far)
        # Every confident region of at least min_area_px comes back, less what the outline's
        # simplification may cut (it moves by at most epsilon_px); smaller ones are dropped,
        # as documented. The bound is derived, not measured: this tiny model's regions are
        # 8 to 15 px across, where 2 px of outline is a large share.
        assert overlap >= promised, (fmt, overlap, promised, confident)


#: ``preannotation.min_area_px`` and ``epsilon_px`` of configs/select/default.yaml.
MIN_AREA_PX, EPSILON_PX = 64, 2.0


def _away_from_boundaries(label: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool: pixels with one class in their (2 radius + 1)^2 square of ``label``."""
    import cv2

    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    inside = np.zeros(label.shape, bool)
    for value in np.unique(label):
        # Erosion's border default keeps pixels at the image edge: only class edges count.
        inside |= cv2.erode((label == value).astype(np.uint8), kernel).astype(bool)
    return inside


def _large_regions(classes: np.ndarray, min_area: int, epsilon: float) -> tuple[np.ndarray, int]:
    """Pixels of 4-connected one-class regions of ``min_area`` pixels or more, and a floor.

    Returns (H, W) bool of those regions and the least of their pixels an outline moved by
    at most ``epsilon`` px must still hold: per region, its area less ``epsilon`` times its
    boundary pixels (those with a 4-neighbour outside). scipy's labelling, not the
    exporter's OpenCV one, so the two are independent.
    """
    from scipy import ndimage

    keep = np.zeros(classes.shape, bool)
    least = 0
    for value in np.unique(classes[classes != 255]):
        regions, count = ndimage.label(classes == value)  # 4-connectivity: the default
        sizes = np.bincount(regions.ravel(), minlength=count + 1)
        sizes[0] = 0
        large = sizes[regions] >= min_area
        keep |= large
        boundary = large & ~ndimage.binary_erosion(large, border_value=0)
        edges = np.bincount(regions[boundary], minlength=count + 1)
        big = np.flatnonzero(sizes >= min_area)
        least += int(np.maximum(0, sizes[big] - epsilon * edges[big]).sum())
    return keep, least


def _frames_folder(survey_log: Path, dst: Path, every: int, named_by_stamp: bool) -> list[int]:
    dst.mkdir(parents=True)
    stamps = sorted(int(p.stem) for p in (survey_log / "camera" / "front").glob("*.png"))
    chosen = stamps[::every]
    for i, stamp in enumerate(chosen):
        name = f"{stamp}.png" if named_by_stamp else f"view_{i:03d}.png"
        shutil.copyfile(survey_log / "camera" / "front" / f"{stamp}.png", dst / name)
    return chosen


def test_a_folder_of_images_with_an_interventions_csv(survey_log, seen, tmp_path):
    _, checkpoint = seen
    stamps = _frames_folder(survey_log, tmp_path / "frames", 4, named_by_stamp=True)
    event = stamps[10]
    csv = tmp_path / "interventions.csv"
    csv.write_text(f"stamp_ns,who\n{event},safety driver\n")
    out = tmp_path / "sel"
    result = run_cli(
        "select", tmp_path / "frames", "--checkpoint", checkpoint, "--out", out,
        "--budget", "3", "--interventions", csv, "--min-gap", "0", "--set", "event_picks=true",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    table = pd.read_parquet(out / "signals.parquet")
    assert table["stamp_ns"].astype("int64").tolist() == stamps  # stamps from the file names
    assert table["reverse"].isna().all()  # no poses: not measured
    before = table["stamp_ns"].astype("int64").between(event - 3 * SECOND, event)
    assert (table.loc[before, "intervention"] > 0).all()
    assert (table.loc[~before, "intervention"] == 0).all()
    picks = pd.read_csv(out / "selection.csv")
    assert picks["frame"].iloc[0] == f"{event}.png"  # the event's window gets the first pick
    assert (out / "images" / f"{event}.png").is_file() and (out / "annotations.xml").is_file()


def test_a_folder_of_images_without_stamps(survey_log, seen, tmp_path):
    _, checkpoint = seen
    _frames_folder(survey_log, tmp_path / "frames", 6, named_by_stamp=False)
    out = tmp_path / "sel"
    result = run_cli(
        "select", tmp_path / "frames", "--checkpoint", checkpoint, "--out", out, "--budget", "4"
    )
    assert result.code == 0, result.stderr
    picks = pd.read_csv(out / "selection.csv")
    assert len(picks) == 4 and picks["stamp_ns"].isna().all()
    assert set(picks["frame"]) <= {p.name for p in (tmp_path / "frames").iterdir()}
    assert picks["novelty"].isna().all()  # no --against


def test_bad_input_exits_2_and_writes_nothing(survey_log, seen, tmp_path):
    data, checkpoint = seen
    frames = tmp_path / "frames"
    _frames_folder(survey_log, frames, 20, named_by_stamp=False)
    no_column = tmp_path / "bad.csv"
    no_column.write_text("time\n1\n")
    bad_config = tmp_path / "bad.yaml"
    bad_config.write_text("weights: {speed: 2}\n")
    out = tmp_path / "sel"
    base = ["select", survey_log, "--checkpoint", checkpoint, "--out", out]
    cases = [
        (["select", tmp_path / "nope", "--checkpoint", checkpoint, "--out", out, "--budget", "2"],
         ("nope", "no such folder")),
        ([*base, "--budget", "0"], ("--budget",)),
        ([*base, "--budget", "2", "--camera", "rear"], ("no camera 'rear'", "front")),
        ([*base, "--budget", "2", "--interventions", no_column], ("bad.csv", "stamp_ns")),
        ([*base, "--budget", "2", "--against", frames], ("frames",)),
        ([*base, "--budget", "2", "--config", bad_config], ("bad.yaml", "speed")),
        ([*base[:3], tmp_path / "none.safetensors", *base[4:], "--budget", "2"],
         ("none.safetensors",)),
        (["select", frames, "--checkpoint", checkpoint, "--out", out, "--budget", "2",
          "--interventions", tmp_path / "bad.csv"], ("bad.csv",)),
        (["select", frames, "--checkpoint", checkpoint, "--out", out, "--budget", "2",
          "--camera", "front"], ("--camera",)),
    ]  # fmt: skip
    for args, fragments in cases:
        result = run_cli(*args)
        assert_one_line_error(result, *fragments)
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".sel")]
    out.mkdir()
    assert_one_line_error(run_cli(*base, "--budget", "2"), "sel", "already exists")


def test_a_fleet_of_logs_selects_in_each_as_in_one(survey_log, seen, selection, tmp_path):
    """`fewshot select` of several logs: one selection folder per log, as one log's."""
    data, checkpoint = seen
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("day1", "day2"):
        (logs / name).symlink_to(survey_log, target_is_directory=True)
    out = tmp_path / "fleet"
    result = run_cli(
        "select", str(logs / "day*"), "--checkpoint", checkpoint, "--out", out, "--budget",
        "10", "--against", data, "--min-gap", "2.0",
        "--set", "method=score", "--set", "event_picks=false",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert result.stdout.strip() == f"wrote {out} (2 logs)"
    want = pd.read_csv(selection / "selection.csv")
    for name in ("day1", "day2"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name / "selection.csv"), want)
    assert run_cli("select", "--status", out).stdout.splitlines() == ["day1: done", "day2: done"]


def test_one_measurement_serves_several_budgets_as_each_measured_alone(
    survey_log, seen, selection, tmp_path, monkeypatch
):
    """Each budget's picks from one measurement, as ``fewshot select`` picks them alone."""
    from fewshot_seg.select import selection as module
    from fewshot_seg.select.ranking import load_select_config

    data, checkpoint = seen
    alone = {10: selection / "selection.csv"}
    result = run_cli(
        "select", survey_log, "--checkpoint", checkpoint, "--out", tmp_path / "alone4",
        "--budget", "4", "--against", data, "--min-gap", "2.0",
        "--set", "method=score", "--set", "event_picks=false",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    alone[4] = tmp_path / "alone4" / "selection.csv"
    config = load_select_config("default", ["method=score", "event_picks=false"])
    options = module.SelectOptions(budget=10, min_gap_s=2.0, against=(data,))
    measured = module.measure_frames(survey_log, checkpoint, options=options, config=config)

    def measuring_again(*args, **kwargs):
        raise AssertionError("the frames were measured again")

    monkeypatch.setattr(module, "measure_frames", measuring_again)
    for budget in (10, 4):
        out = tmp_path / f"b{budget}"
        picked = module.select_frames(
            survey_log,
            checkpoint,
            out,
            options=replace(options, budget=budget),
            config=config,
            measured=measured,
        )
        assert len(picked) == budget
        pd.testing.assert_frame_equal(
            pd.read_csv(out / "selection.csv"), pd.read_csv(alone[budget])
        )


def test_the_library_selects_at_the_size_the_checkpoint_was_validated_at(
    survey_log, seen, tmp_path
):
    """``SelectOptions.scale`` None: the checkpoint's validation size, as ``fewshot select``."""
    from fewshot_seg.model import load_model
    from fewshot_seg.model.io import CheckpointScale, save_checkpoint
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.select.selection import SelectOptions, select_frames

    _, checkpoint = seen
    recorded = save_checkpoint(
        load_model(checkpoint), tmp_path / "at96.safetensors", scale=CheckpointScale(None, (96, 72))
    )
    config = load_select_config("default", ["method=score", "event_picks=false"])
    for name, scale, want in (("checkpoint", None, [96, 72]), ("given", (64, 48), [64, 48])):
        out = tmp_path / name
        select_frames(
            survey_log, recorded, out, options=SelectOptions(budget=3, scale=scale), config=config
        )
        assert yaml.safe_load((out / "select.yaml").read_text())["scale"] == want, name
