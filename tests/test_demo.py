"""`fewshot demo`: the same-day loop, small, end to end; its report and summary.json.

The demo's claims (hazard IoUs, few-shot gain, colour baseline, map) are measured at its
default size by `make demo` (docs/synth.md, docs/results/demo_seeds.md); at this test size
the training is too short to mean anything, so these tests check the pipeline's structure:
the forward camera, the shots picked by `fewshot select` from the survey beside random
ones, the held-out survey as the test split, the new map scores, and that every figure is
where the schema says, equal to the file it comes from.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error

from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.workflows.demo import BIOMES, NEW_BIOME, OUT_OF_BIOME

CLASSES = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]
SHOTS = 10
# Drives at 20 % of the demo's rate and a third of its firings, small images, one epoch of
# few-shot training: the structure at the least work (the world is most of the fixture).
RATE_HZ, AZIMUTH_STEPS = 0.5, 200
FINETUNE_EPOCHS = 1


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    from conftest import run_cli

    out = tmp_path_factory.mktemp("demo") / "demo"
    result = run_cli(
        "demo", "--out", out, "--images", "12", "--epochs", "2",
        "--finetune-epochs", str(FINETUNE_EPOCHS), "--shots", str(SHOTS), "--size", "96x64",
        "--threads", "1", "--jobs", "1",  # the runs in this process: no start-up of workers
        "--rate", str(RATE_HZ), "--azimuth-steps", str(AZIMUTH_STEPS),
    )  # fmt: skip
    assert result.code == 0, result.stderr
    return out


@pytest.mark.slow
def test_demo_report_holds_every_table_and_picture(small_demo):
    report = (small_demo / "report.md").read_text()
    headings = ("## Datasets", "## What to label", "## Segmentation", "## Semantic voxel map")
    for heading in (*headings, "## Time"):
        assert heading in report
    assert "| range |" in report and "| bayes |" in report
    assert f"| colour_baseline | select | {SHOTS} |" in report
    assert f"| segmenter | random | {SHOTS} |" in report and "| segmenter | – | 0 |" in report
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    for link in pictures:
        assert (small_demo / link).is_file(), link
    assert any("confusion.png" in p for p in pictures)
    assert any("bev.png" in p for p in pictures)
    assert any("samples/" in p for p in pictures)
    assert any("miou_vs_shots.png" in p for p in pictures)
    assert any(p.endswith(f"select/b{SHOTS}/preview.png") for p in pictures)


@pytest.mark.slow
def test_summary_holds_every_key_of_the_schema(small_demo):
    from fewshot_seg.labels.stats import dataset_stats

    summary = json.loads((small_demo / "summary.json").read_text())
    assert {"composition", "segmentation", "map", "map_model", "seconds"} <= set(summary)
    # composition: the out-of-biome sets and the new biome's labelled picks, as `fewshot
    # stats` of their sparse labels gives it
    world = small_demo / "world"
    folders = [world / "datasets" / b / "sparse6" for b in OUT_OF_BIOME]
    table = dataset_stats([*folders, small_demo / "labelled" / f"select_b{SHOTS}"])
    assert set(summary["composition"]) == set(BIOMES)
    for biome, entry in summary["composition"].items():
        assert set(entry) == {"images", "labelled_pct", *(f"{c}_pct" for c in CLASSES)}
        assert entry["images"] == table.loc[biome, "images"]
        assert entry["water_pct"] == pytest.approx(table.loc[biome, "water_pct"], abs=0.01)
    assert summary["composition"][NEW_BIOME]["images"] == SHOTS
    # segmentation: zero-shot, then select and random picks, segmenter and colour baseline
    seg = summary["segmentation"]
    assert seg["new_biome"] == NEW_BIOME == "chaparral"
    keys = {(r["model"], r["picks"], r["shots"]) for r in seg["rows"]}
    expected = {(m, None, 0) for m in ("segmenter", "colour_baseline")}
    expected |= {
        (m, p, SHOTS) for m in ("segmenter", "colour_baseline") for p in ("select", "random")
    }
    assert keys == expected
    for row in seg["rows"]:
        assert set(row) == {"model", "picks", "shots", "iou", "miou"}
        assert set(row["iou"]) == set(CLASSES)
        assert all(v is None or 0 <= v <= 100 for v in row["iou"].values())
        if row["model"] == "colour_baseline":
            name = "n0" if row["picks"] is None else f"{row['picks']}_n{SHOTS}"
            folder = small_demo / "colour_baseline" / name
        elif row["picks"] is None:
            folder = small_demo / "experiment/zero_shot/runs/zero_shot_n0_seed0/eval"
        else:
            pattern = f"select_b{SHOTS}_n*_seed0" if row["picks"] == "select" else "random_n*"
            folder = next((small_demo / "experiment/few_shot/runs").glob(pattern)) / "eval"
        metrics = json.loads((folder / "metrics.json").read_text())
        assert row["miou"] == pytest.approx(metrics["miou"], abs=0.01)
        assert row["iou"]["water"] == pytest.approx(metrics["iou"]["water"], abs=0.01)
    # map: range and bayes of the learned model's map, as map-eval wrote them
    written = json.loads((small_demo / "maps/popup/eval/map_metrics.json").read_text())
    assert set(written["methods"]) == set(summary["map"]) == {"range", "bayes"}
    for method, entry in summary["map"].items():
        truth = written["methods"][method]
        for key in ("hazard_response_frames", "hazard_prealarm_fraction"):
            assert entry[key] == truth[key], key
        assert entry["miou"] == pytest.approx(truth["miou"], abs=0.01)
        assert set(entry["iou"]) == set(CLASSES)
        frames = entry["hazard_response_frames"]
        assert frames is None or (isinstance(frames, int) and frames >= 0)
        for key in ("reverse_degraded_fraction", "hazard_prealarm_fraction"):
            assert 0 <= entry[key] <= 1, key
    # The maps' model is the most shots select picked (not chosen by the held-out mIoU).
    picked = [r["shots"] for r in summary["segmentation"]["rows"] if r.get("picks") == "select"]
    assert summary["map_model"] == {"picks": "select", "shots": max(picked)}
    # the creek crossing: the same model's map of the water drive, as its map-eval wrote it
    written = json.loads((small_demo / "maps/water_crossing/eval/map_metrics.json").read_text())
    assert set(written["methods"]) == set(summary["water_crossing_map"]) == {"range", "bayes"}
    for method, entry in summary["water_crossing_map"].items():
        assert entry["miou"] == pytest.approx(written["methods"][method]["miou"], abs=0.01)
    scenario = yaml.safe_load((world / "logs/water/scenario.yaml").read_text())
    assert scenario["scenario"] == "water" and scenario["biome"] == NEW_BIOME
    seconds = summary["seconds"]
    assert "total" in seconds and len(seconds) >= 5
    assert seconds["total"] >= sum(v for k, v in seconds.items() if k != "total") - 1


@pytest.mark.slow
def test_every_drive_looks_through_the_forward_camera(small_demo):
    """No camera pitch special to the demo: summary.json records `synth log`'s default."""
    from fewshot_seg.synth.log import LogOptions

    pitch = json.loads((small_demo / "summary.json").read_text())["options"]
    assert pitch["drive_camera_pitch_deg"] == LogOptions().camera_pitch_deg == 6.0
    assert (pitch["drive_rate_hz"], pitch["drive_azimuth_steps"]) == (RATE_HZ, AZIMUTH_STEPS)
    for drive in ("survey", "test_drive", "popup", "water"):
        calibration = yaml.safe_load((small_demo / "world/logs" / drive / "log.yaml").read_text())
        T = np.array(calibration["cameras"]["front"]["T_vehicle_camera"])
        optical_axis = T[:3, 2]  # the camera's z axis in the vehicle frame
        assert np.degrees(np.arcsin(-optical_axis[2])) == pytest.approx(6.0), drive


@pytest.mark.slow
def test_the_model_sees_the_images_at_twice_their_size(small_demo):
    """--model-scale (2): the checkpoints record it, and evaluation, select and the maps use it.

    Training crops come from images at --size; the checkpoints' validation size is twice it,
    and every stage that runs a model resizes to it, as the CLI commands would.
    """
    from fewshot_seg.model.io import checkpoint_scale

    options = json.loads((small_demo / "summary.json").read_text())["options"]
    assert options["model_scale"] == 2 and options["size"] == [96, 64]
    model_size = [192, 128]
    report = (small_demo / "report.md").read_text()
    assert "resized to 192x128 for the model (the size its checkpoints were validated" in report
    runs = sorted((small_demo / "experiment").glob("*/runs/*"))
    assert len(runs) == 3  # zero-shot, select and random picks
    for run in runs:
        checkpoints = sorted((run / "checkpoints").glob("*.safetensors"))
        assert checkpoints, run
        for checkpoint in checkpoints:
            recorded = checkpoint_scale(checkpoint)
            assert list(recorded.train) == [96, 64], checkpoint
            assert list(recorded.validation) == model_size, checkpoint
        assert json.loads((run / "eval/metrics.json").read_text())["scale"] == model_size
    picked = yaml.safe_load((small_demo / f"select/b{SHOTS}/select.yaml").read_text())
    assert picked["scale"] == model_size
    for drive in ("popup", "water_crossing"):
        for fusion in ("range", "bayes"):
            made = yaml.safe_load((small_demo / "maps" / drive / fusion / "map.yaml").read_text())
            assert made["scale"] == model_size, (drive, fusion)


def test_every_model_is_scored_and_maps_refined_by_the_guided_filter(small_demo):
    """--refine guided (the default): every run's evaluation and both drives' model maps.

    The simulated segmenter's map is of the log's own semantics: nothing to refine.
    """
    settings = {"eps": 1e-4, "radius_patches": 1.0}
    assert json.loads((small_demo / "summary.json").read_text())["options"]["refine"] == "guided"
    runs = sorted((small_demo / "experiment").glob("*/runs/*"))
    assert len(runs) == 3
    for run in runs:
        assert json.loads((run / "eval/metrics.json").read_text())["refine"] == settings, run
    for drive in ("popup", "water_crossing"):
        for fusion in ("range", "bayes"):
            made = yaml.safe_load((small_demo / "maps" / drive / fusion / "map.yaml").read_text())
            assert made["refine"] == settings, (drive, fusion)
    simulated = yaml.safe_load((small_demo / "maps/simulated/range/map.yaml").read_text())
    assert simulated["refine"] is None


@pytest.mark.slow
def test_no_drive_shares_a_world(small_demo):
    """The shots' survey, the test split's survey and the mapped drives are other worlds."""
    logs = small_demo / "world" / "logs"
    survey = yaml.safe_load((logs / "survey" / "scenario.yaml").read_text())
    held_out = yaml.safe_load((logs / "test_drive" / "scenario.yaml").read_text())
    seeds = {"survey": {s["seed"] for s in survey["segments"]}}
    seeds["test"] = {s["seed"] for s in held_out["segments"]}
    for drive in ("popup", "water"):
        seeds[drive] = {yaml.safe_load((logs / drive / "scenario.yaml").read_text())["seed"]}
    assert not seeds["survey"] & seeds["test"]
    assert not (seeds["survey"] | seeds["test"]) & (seeds["popup"] | seeds["water"])
    test = read_dataset(small_demo / "world" / "test")
    assert test.info.extra["frames"]["log"].endswith("test_drive")
    assert test.info.extra["frames"]["labels"] == "dense"


@pytest.mark.slow
def test_few_shot_runs_train_on_the_picks_or_on_random_survey_frames(small_demo):
    zero = small_demo / "experiment/zero_shot/runs/zero_shot_n0_seed0"
    picks = pd.read_csv(small_demo / "select" / f"b{SHOTS}" / "selection.csv")
    assert 1 <= len(picks) <= SHOTS
    runs = small_demo / "experiment" / "few_shot" / "runs"
    chosen = next(runs.glob(f"select_b{SHOTS}_n*_seed0"))
    random_run = runs / f"random_n{SHOTS}_seed0"
    for run in (chosen, random_run):
        config = yaml.safe_load((run / "config.yaml").read_text())
        assert config["model"]["pretrained"] == str(
            (zero / "checkpoints" / "best.safetensors").resolve()
        )
        assert config["epochs"] == FINETUNE_EPOCHS
    composition = pd.read_csv(chosen / "composition.csv", dtype=str)
    in_biome = composition[composition["biome"] == NEW_BIOME]
    stamps = sorted(in_biome["image"].str.extract(r"front_(\d+)")[0].astype(np.int64))
    assert stamps == sorted(picks["stamp_ns"])  # exactly the picks (train + val)
    composition = pd.read_csv(random_run / "composition.csv", dtype=str)
    drawn = composition[composition["biome"] == NEW_BIOME]
    assert len(drawn) == SHOTS and drawn["image"].str.contains("survey_frames").all()
    assert set(composition["biome"]) == set(BIOMES)


@pytest.mark.slow
def test_demo_select_scores_its_preannotations_against_the_survey_labels(small_demo):
    picks = pd.read_csv(small_demo / "select" / f"b{SHOTS}" / "selection.csv")
    assert picks["preannotated_share"].between(0, 1).all()
    scored = picks["preannotation_accuracy"].dropna()
    assert len(scored) and scored.between(0, 1).all()
    assert (small_demo / "select" / f"b{SHOTS}" / "annotations.xml").is_file()


@pytest.mark.slow
def test_no_map_holds_a_class_a_map_cannot_hold(small_demo):
    from fewshot_seg.core.ontology import load_ontology

    ontology = load_ontology("offroad6")
    off_map = [ontology.index(c) for c in ontology.off_map]
    assert off_map  # sky
    maps = sorted((small_demo / "maps").glob("*/*/voxels.parquet"))
    assert len(maps) == 6  # popup, water crossing, simulated; range and bayes each
    for path in maps:
        classes = pd.read_parquet(path, columns=["class"])["class"]
        assert not classes.isin(off_map).any(), path


def test_demo_never_replaces_a_user_folder(cli, tmp_path):
    (tmp_path / "precious.txt").write_text("keep")
    assert_one_line_error(cli("demo", "--out", tmp_path), "not a demo folder")
    assert (tmp_path / "precious.txt").read_text() == "keep"
