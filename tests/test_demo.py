"""`fewshot demo`: the whole pipeline, small, end to end; its report and summary.json.

The demo's claims (hazard IoUs, few-shot gain, colour baseline, map) are measured at its
default size by `make demo` (docs/synth.md); at this test size the training is too short to
mean anything, so these tests check the pipeline and that every figure is where the schema
says, equal to the files it comes from.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error

from fewshot_seg.workflows.demo import BIOMES, NEW_BIOME

CLASSES = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    from conftest import run_cli

    out = tmp_path_factory.mktemp("demo") / "demo"
    result = run_cli(
        "demo", "--out", out, "--images", "20", "--epochs", "3", "--finetune-epochs", "2",
        "--shots", "10", "--size", "128x96", "--threads", "1",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    return out


@pytest.mark.slow
def test_demo_report_holds_every_table_and_picture(small_demo):
    report = (small_demo / "report.md").read_text()
    headings = ("## Datasets", "## Segmentation", "## Semantic voxel map", "## What to label")
    for heading in (*headings, "## Time"):
        assert heading in report
    assert "| range |" in report and "| bayes |" in report
    assert "| colour_baseline | 10 |" in report and "| segmenter | 0 |" in report
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (small_demo / link).is_file(), link
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert any("confusion.png" in p for p in pictures)
    assert any("bev.png" in p for p in pictures)
    assert any("samples/" in p for p in pictures)
    assert any("miou_vs_shots.png" in p for p in pictures)
    assert any(p.endswith("select/preview.png") for p in pictures)


@pytest.mark.slow
def test_summary_holds_every_key_of_the_schema(small_demo):
    from fewshot_seg.labels.stats import dataset_stats

    summary = json.loads((small_demo / "summary.json").read_text())
    assert {"composition", "segmentation", "map", "seconds"} <= set(summary)
    # composition: every biome, as `fewshot stats` of its sparse labels gives it
    table = dataset_stats([small_demo / "datasets" / b / "sparse6" for b in BIOMES])
    assert set(summary["composition"]) == set(BIOMES)
    for biome, entry in summary["composition"].items():
        assert set(entry) == {"images", "labelled_pct", *(f"{c}_pct" for c in CLASSES)}
        assert entry["images"] == 20 == table.loc[biome, "images"]
        assert entry["water_pct"] == pytest.approx(table.loc[biome, "water_pct"], abs=0.01)
    # segmentation: the segmenter and the colour baseline at 0 and 10 shots
    seg = summary["segmentation"]
    assert seg["new_biome"] == NEW_BIOME == "chaparral"
    keys = {(r["model"], r["shots"]) for r in seg["rows"]}
    assert keys == {(m, n) for m in ("segmenter", "colour_baseline") for n in (0, 10)}
    for row in seg["rows"]:
        assert set(row) == {"model", "shots", "iou", "miou"} and set(row["iou"]) == set(CLASSES)
        assert all(v is None or 0 <= v <= 100 for v in row["iou"].values())
        folder = (
            small_demo / "colour_baseline" / f"n{row['shots']}"
            if row["model"] == "colour_baseline"
            else next((small_demo / "experiment").glob(f"*/runs/*_n{row['shots']}_seed0")) / "eval"
        )
        metrics = json.loads((folder / "metrics.json").read_text())
        assert row["miou"] == pytest.approx(metrics["miou"], abs=0.01)
        assert row["iou"]["water"] == pytest.approx(metrics["iou"]["water"], abs=0.01)
    # map: range and bayes of the learned model's map, as map-eval wrote them
    written = json.loads((small_demo / "maps" / "eval" / "map_metrics.json").read_text())
    assert set(written["methods"]) == set(summary["map"]) == {"range", "bayes"}
    for method, entry in summary["map"].items():
        truth = written["methods"][method]
        assert entry["hazard_response_frames"] == truth["hazard_response_frames"]
        assert entry["miou"] == pytest.approx(truth["miou"], abs=0.01)
        assert {"hazard_response_frames", "reverse_degraded_fraction", "iou", "miou"} <= set(entry)
        assert set(entry["iou"]) == set(CLASSES)
        frames = entry["hazard_response_frames"]
        assert frames is None or (isinstance(frames, int) and frames >= 0)
        assert 0 <= entry["reverse_degraded_fraction"] <= 1
    # the creek crossing: the same model's map of the water drive, as its map-eval wrote it
    written = json.loads(
        (small_demo / "maps" / "water_crossing" / "eval" / "map_metrics.json").read_text()
    )
    assert set(written["methods"]) == set(summary["water_crossing_map"]) == {"range", "bayes"}
    for method, entry in summary["water_crossing_map"].items():
        assert entry["miou"] == pytest.approx(written["methods"][method]["miou"], abs=0.01)
        assert set(entry["iou"]) == set(CLASSES)
    scenario = yaml.safe_load((small_demo / "logs" / "water" / "scenario.yaml").read_text())
    assert scenario["scenario"] == "water" and scenario["biome"] == NEW_BIOME
    # both drives look through the camera pitch that summary.json states
    pitch = summary["options"]["drive_camera_pitch_deg"]
    # ... which is the new biome's dataset views' (the camera the in-biome shots come from)
    from fewshot_seg.synth.biomes import get_biome

    assert pitch == get_biome(NEW_BIOME).view_pitch[0]
    for drive in ("popup", "water"):
        calibration = yaml.safe_load((small_demo / "logs" / drive / "log.yaml").read_text())
        T = np.array(calibration["cameras"]["front"]["T_vehicle_camera"])
        optical_axis = T[:3, 2]  # the camera's z axis in the vehicle frame
        assert np.degrees(np.arcsin(-optical_axis[2])) == pytest.approx(pitch)
    # seconds: every stage and the total
    seconds = summary["seconds"]
    assert "total" in seconds and len(seconds) >= 5
    assert seconds["total"] >= sum(v for k, v in seconds.items() if k != "total") - 1


@pytest.mark.slow
def test_few_shot_runs_start_from_the_zero_shot_encoder(small_demo):
    zero = next((small_demo / "experiment" / "zero_shot" / "runs").glob("*_n0_seed0"))
    few = next((small_demo / "experiment" / "few_shot" / "runs").glob("*_n10_seed0"))
    config = yaml.safe_load((few / "config.yaml").read_text())
    assert config["model"]["pretrained"] == str(
        (zero / "checkpoints" / "best.safetensors").resolve()
    )
    assert config["epochs"] == 2 and config["augment"]["cat_max_ratio"] == 0.75
    composition = pd.read_csv(few / "composition.csv")
    assert set(composition["biome"]) == set(BIOMES)
    assert (composition["biome"] == NEW_BIOME).sum() == 10  # the shots (train + val)


@pytest.mark.slow
def test_demo_selects_frames_to_label_before_the_reverse(small_demo):
    picks = pd.read_csv(small_demo / "select" / "selection.csv")
    assert 1 <= len(picks) <= 6 and (small_demo / "select" / "annotations.xml").is_file()
    meta = yaml.safe_load((small_demo / "select" / "select.yaml").read_text())
    assert len(meta["reverses_ns"]) == 1  # the popup drive backs out once
    reverse = meta["reverses_ns"][0]
    before = picks["stamp_ns"].between(reverse - 3_000_000_000, reverse)
    assert (picks.loc[before, "reason"] == "reverse").any()


def test_demo_never_replaces_a_user_folder(cli, tmp_path):
    (tmp_path / "precious.txt").write_text("keep")
    assert_one_line_error(cli("demo", "--out", tmp_path), "not a demo folder")
    assert (tmp_path / "precious.txt").read_text() == "keep"
