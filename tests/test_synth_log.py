"""`fewshot synth log`.

The log folder contract (docs/formats.md, "The robot log"), ground-truth voxels, determinism,
and that the popup scenario separates range from Bayesian fusion.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import SYNTH_SMALL as SMALL
from conftest import assert_one_line_error, tree_digest


@pytest.fixture(scope="module")
def water_log(tmp_path_factory) -> Path:
    from conftest import run_cli

    out = tmp_path_factory.mktemp("water") / "log"
    result = run_cli(
        "synth",
        "log",
        out,
        "--scenario",
        "water",
        "--biome",
        "forest",
        "--seed",
        "2",
        "--rate",
        "1",
        *SMALL,
    )
    assert result.code == 0, result.stderr
    return out


@pytest.mark.slow
def test_log_folder_has_the_design_layout(popup_log):
    calibration = yaml.safe_load((popup_log / "log.yaml").read_text())
    assert calibration["ontology"] == "offroad6"
    cam = calibration["cameras"]["front"]
    assert (cam["width"], cam["height"]) == (128, 96)
    assert len(cam["K"]) == 4 and cam["dist"] == [0.0] * 5
    T = np.array(cam["T_vehicle_camera"])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    # OpenCV axes: the camera's z (forward) is about the vehicle's x.
    assert T[0, 2] > 0.9
    assert np.array(calibration["lidars"]["velodyne"]["T_vehicle_lidar"]).shape == (4, 4)
    poses = pd.read_csv(popup_log / "poses.csv")
    assert list(poses.columns) == ["stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]
    assert poses["stamp_ns"].is_monotonic_increasing
    stamps = poses["stamp_ns"].astype(str).tolist()
    for folder, suffix in (
        ("lidar/velodyne", ".bin"),
        ("camera/front", ".png"),
        ("semantics/front", ".npy"),
        ("stereo/front", ".npy"),
    ):
        names = sorted(p.stem for p in (popup_log / folder).iterdir())
        assert names == sorted(stamps), folder
        assert all((popup_log / folder / f"{s}{suffix}").is_file() for s in stamps[:3])
    scan = np.fromfile(popup_log / "lidar/velodyne" / f"{stamps[0]}.bin", np.float32)
    assert scan.size % 4 == 0 and scan.size > 4000
    sem = np.load(popup_log / "semantics/front" / f"{stamps[0]}.npy")
    assert sem.dtype == np.float16 and sem.shape == (6, 96, 128)
    np.testing.assert_allclose(sem.astype(np.float32).sum(0), 1.0, atol=1e-2)
    stereo = np.load(popup_log / "stereo/front" / f"{stamps[0]}.npy")
    assert stereo.dtype == np.float32 and stereo.ndim == 2 and stereo.shape[1] == 3
    assert (stereo[:, 2] > 0).all()


@pytest.mark.slow
def test_log_loads_with_the_mapping_reader(popup_log):
    from fewshot_seg.formats.logs import folder

    log = folder.LogFolder(popup_log)
    assert log.num_scans() == len(pd.read_csv(popup_log / "poses.csv"))
    assert log.has_semantics and "front" in log.stereo
    ref = next(iter(log.iter_scans()))
    assert folder.read_scan(ref.path).shape[1] == 4
    assert folder.read_semantics(log.semantics_path("front", ref.stamp), 6).shape == (6, 96, 128)


@pytest.mark.slow
def test_lidar_camera_and_poses_agree(popup_log):
    """LiDAR points projected with the log's calibration land on pixels of their own class."""
    from fewshot_seg.core import geometry
    from fewshot_seg.formats.images import read_label
    from fewshot_seg.formats.logs import folder
    from fewshot_seg.synth.segmenter_sim import ours10_to_offroad6

    log = folder.LogFolder(popup_log)
    camera = log.calibration.cameras["front"]
    gt = pd.read_parquet(popup_log / "gt_voxels.parquet").set_index(["ix", "iy", "iz"])
    agree = []
    for ref in list(log.iter_scans())[5:8]:
        T = log.poses.at(ref.stamp)
        world = geometry.apply_transform(
            T @ log.calibration.lidars["velodyne"], folder.read_scan(ref.path)[:, :3]
        )
        local = geometry.apply_transform(
            geometry.invert_transform(T @ camera.T_vehicle_camera), world
        )
        idx, uv = geometry.project_points(local, camera)
        label = ours10_to_offroad6(read_label(popup_log / "gt/front" / f"{ref.stamp}.png"))
        pixel = label[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        keys = pd.MultiIndex.from_arrays(list(np.floor(world[idx] / 0.2).astype(np.int32).T))
        truth = gt["class"].reindex(keys).to_numpy()
        seen = ~np.isnan(truth)
        agree.append((pixel[seen] == truth[seen]).mean())
    # Not 1: the LiDAR sits higher than the camera and sees through bushes.
    assert np.mean(agree) > 0.65


@pytest.mark.slow
def test_gt_voxels_table(popup_log):
    meta = yaml.safe_load((popup_log / "scenario.yaml").read_text())
    gt = pd.read_parquet(popup_log / meta["gt_voxels"]["path"])
    size = meta["gt_voxels"]["voxel_size"]
    assert size == 0.2
    for column, dtype in (
        ("ix", "int32"),
        ("iy", "int32"),
        ("iz", "int32"),
        ("class", "int16"),
        ("class_ours10", "int16"),
        ("object_id", "int32"),
    ):
        assert str(gt[column].dtype) == dtype, column
    assert not gt.duplicated(["ix", "iy", "iz"]).any()
    np.testing.assert_allclose(gt["x"], (gt["ix"] + 0.5) * size, atol=1e-4)
    from fewshot_seg.synth.segmenter_sim import ours10_to_offroad6

    np.testing.assert_array_equal(gt["class"], ours10_to_offroad6(gt["class_ours10"].to_numpy()))
    # The hazard's voxels are obstacles, around the rock's centre.
    rock = gt[gt["object_id"] == meta["hazard"]["object_id"]]
    assert len(rock) == meta["hazard"]["voxels"] > 10
    assert (rock["class"] == 3).all()
    centre = np.array(meta["hazard"]["centre"])
    assert np.linalg.norm(rock[["x", "y", "z"]].mean().to_numpy() - centre) < 1.0
    assert {0, 1, 2, 3} <= set(gt["class"].unique())


@pytest.mark.slow
def test_popup_events_order(popup_log):
    meta = yaml.safe_load((popup_log / "scenario.yaml").read_text())
    events = meta["events"]
    glimpse = events["first_glimpse_scan"]["index"]
    close = events["first_close_scan"]["index"]
    reverse = events["reverse_scan"]["index"]
    assert 10 < glimpse <= close < reverse < meta["scans"] - 10
    visible = np.array(meta["hazard"]["visible_pixels"])
    assert (visible[: glimpse - 3] == 0).all()  # hidden behind the bush from afar
    assert (visible[-10:] == 0).all()  # and again after the reverse
    assert visible.max() > 100
    poses = pd.read_csv(popup_log / "poses.csv")
    x = poses["x"].to_numpy()
    assert x[reverse + 1] < x[reverse - 1] and x[-1] < 1.0  # backed out to the start


def _map_until(log: Path, last_scan: int, fusion: str, work: Path) -> pd.DataFrame:
    """The map of the log's scans 0..last_scan (a view of the log with later scans hidden)."""
    from fewshot_seg.mapping.build_map import MapOptions, build_map

    view = work / f"view_{last_scan}"
    if not view.exists():
        view.mkdir()
        for name in ("log.yaml", "poses.csv", "camera", "semantics", "stereo"):
            os.symlink(log / name, view / name)
        (view / "lidar/velodyne").mkdir(parents=True)
        stamps = sorted(int(p.stem) for p in (log / "lidar/velodyne").iterdir())
        for stamp in stamps[: last_scan + 1]:
            os.symlink(log / f"lidar/velodyne/{stamp}.bin", view / f"lidar/velodyne/{stamp}.bin")
    out = work / f"map_{fusion}_{last_scan}"
    shutil.rmtree(out, ignore_errors=True)
    # Without the occlusion test (G-VOM has none, nor the paper's mapper): the far views then
    # paint the shrub's pixels onto the rock's returns behind it, the outvoting this scenario
    # is built to show. With it those votes are never cast (tests/test_occlusion.py).
    build_map(view, out, MapOptions(fusion=fusion, voxel_size=0.2, occlusion=False))
    return pd.read_parquet(out / "voxels.parquet")


@pytest.mark.slow
def test_popup_separates_range_from_bayesian_fusion(popup_log, tmp_path):
    """Range fusion marks the close-seen rock obstacle at once and keeps it after the reverse.

    Bayesian fusion, outvoted by the many far views, does neither (mapped without the
    occlusion test, which would keep the far views' shrub pixels off the rock).
    """
    pytest.importorskip("fewshot_seg.mapping.build_map")
    meta = yaml.safe_load((popup_log / "scenario.yaml").read_text())
    close = pd.DataFrame(meta["hazard"]["close_voxels"], columns=["ix", "iy", "iz", "scan"])
    first = meta["events"]["first_close_scan"]["index"]
    reverse = meta["events"]["reverse_scan"]["index"]
    last = meta["scans"] - 1
    share = {}
    for fusion in ("range", "bayes"):
        for k in (first + 1, reverse - 1, last):
            m = _map_until(popup_log, k, fusion, tmp_path)
            seen = close[close["scan"] <= min(k, first + 1)]
            joined = seen.merge(m, on=["ix", "iy", "iz"], how="left")
            share[fusion, k] = float((joined["class"] == 3).mean())
    assert share["range", first + 1] > 0.7
    # (A voxel may still change when re-measured from the same closest range.)
    assert share["range", last] >= share["range", reverse - 1] - 0.06
    assert share["bayes", first + 1] < share["range", first + 1] - 0.3
    assert share["bayes", last] < share["range", last] - 0.3

    # Range fusion keeps what it had right before the reverse (<= 1 % degraded).
    gt = pd.read_parquet(popup_log / "gt_voxels.parquet")[["ix", "iy", "iz", "class"]]
    before = _map_until(popup_log, reverse - 1, "range", tmp_path)
    after = _map_until(popup_log, last, "range", tmp_path)
    right = gt.merge(before, on=["ix", "iy", "iz"], suffixes=("_gt", ""))
    right = right[right["class"] == right["class_gt"]]
    later = right[["ix", "iy", "iz", "class_gt"]].merge(after, on=["ix", "iy", "iz"])
    assert (later["class"] != later["class_gt"]).mean() <= 0.01


@pytest.mark.slow
def test_water_scenario_has_water_truth_and_stereo_holes(water_log):
    from fewshot_seg.formats.images import read_label

    gt = pd.read_parquet(water_log / "gt_voxels.parquet")
    meta = yaml.safe_load((water_log / "scenario.yaml").read_text())
    water = gt[gt["class"] == 4]
    assert len(water) > 50
    assert abs(np.median(water["x"]) - meta["creek"]["x"]) < 4.0
    cam = yaml.safe_load((water_log / "log.yaml").read_text())["cameras"]["front"]
    fx, fy, cx, cy = cam["K"]
    stride = meta["options"]["stereo_stride"]
    found = {"water": 0, "dry": 0}
    possible = {"water": 0, "dry": 0}
    for path in sorted((water_log / "stereo/front").iterdir()):
        label = read_label(water_log / "gt/front" / f"{path.stem}.png")
        pts = np.load(path)
        u = np.clip(np.rint(fx * pts[:, 0] / pts[:, 2] + cx).astype(int), 0, cam["width"] - 1)
        v = np.clip(np.rint(fy * pts[:, 1] / pts[:, 2] + cy).astype(int), 0, cam["height"] - 1)
        on_water = label[v, u] == 8
        found["water"] += int(on_water.sum())
        found["dry"] += int((~on_water & (label[v, u] != 9)).sum())
        grid = label[::stride, ::stride]
        possible["water"] += int((grid == 8).sum())
        possible["dry"] += int(((grid != 8) & (grid != 9)).sum())
    assert possible["water"] > 100
    # Holes: most of the water has no stereo point, most of the dry ground has one.
    assert found["water"] / possible["water"] < 0.6
    assert found["dry"] / possible["dry"] > 0.6


@pytest.mark.slow
def test_overhang_canopies_reach_over_the_trail_above_the_vehicle(tmp_path):
    from fewshot_seg.synth.log import LogOptions, write_synth_log

    meta = write_synth_log(
        tmp_path / "log",
        scenario="overhang",
        biome="forest",
        seed=3,
        options=LogOptions(size=(96, 64), rate_hz=1.0, azimuth_steps=450),
    )
    gt = pd.read_parquet(tmp_path / "log" / "gt_voxels.parquet")
    poses = pd.read_csv(tmp_path / "log" / "poses.csv")
    canopy = gt[gt["object_id"].isin(meta["overhang"]["object_ids"])]
    assert len(canopy) > 100
    # Canopy voxels right above the vehicle's track (|y| < 1 m) ...
    over = canopy[canopy["y"].abs() < 1.0]
    assert len(over) > 10
    ground = np.interp(over["x"], poses["x"], poses["z"])
    clearance = over["z"].to_numpy() - ground
    # ... and all of them above the vehicle (the LiDAR is 1.9 m up).
    assert clearance.min() > 2.0
    assert (gt.loc[gt["object_id"].isin(meta["overhang"]["object_ids"]), "class"] == 2).all()


@pytest.mark.slow
def test_same_seed_same_bytes_other_seed_other_world(tmp_path, cli):
    args = ["--scenario", "drive", "--biome", "desert", "--rate", "0.5", *SMALL]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert cli("synth", "log", a, "--seed", "4", *args).code == 0
    assert cli("synth", "log", b, "--seed", "4", *args).code == 0
    assert cli("synth", "log", c, "--seed", "5", *args).code == 0
    da, db, dc = tree_digest(a), tree_digest(b), tree_digest(c)
    assert da == db
    assert da["gt_voxels.parquet"] != dc["gt_voxels.parquet"]


def test_bad_input_is_one_line(tmp_path, cli):
    result = cli("synth", "log", tmp_path / "x", "--scenario", "flood", "--biome", "forest")
    assert_one_line_error(result, "--scenario", "flood")
    result = cli("synth", "log", tmp_path / "x", "--biome", "tundra")
    assert_one_line_error(result, "--biome", "tundra")
    result = cli("synth", "log", tmp_path / "x", "--biome", "forest", "--size", "64")
    assert_one_line_error(result, "--size")
    result = cli("synth", "log", tmp_path / "x", "--biome", "forest", "--rate", "0")
    assert_one_line_error(result, "--rate")
    result = cli("synth", "log", tmp_path / "x", "--biome", "forest", "--azimuth-steps", "2")
    assert_one_line_error(result, "--azimuth-steps")
    result = cli("synth", "log", tmp_path / "x", "--biome", "forest", "--voxel-size", "-1")
    assert_one_line_error(result, "--voxel-size")
    result = cli("synth", "log", tmp_path / "x", "--biome", "forest", "--camera-pitch", "80")
    assert_one_line_error(result, "--camera-pitch")
    (tmp_path / "exists").mkdir()
    result = cli("synth", "log", tmp_path / "exists", "--biome", "forest")
    assert_one_line_error(result, "exists", "already exists")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_camera_pitch_turns_the_camera_down(tmp_path, cli):
    """--camera-pitch.

    The calibration's optical axis points that many degrees below the horizon, and the images
    show less sky than at the default 6 degrees.
    """
    from PIL import Image

    args = ["--scenario", "drive", "--biome", "chaparral", "--rate", "0.5", *SMALL]
    sky = {}
    for pitch in (6, 36):
        log = tmp_path / f"pitch{pitch}"
        assert cli("synth", "log", log, "--camera-pitch", str(pitch), *args).code == 0
        calibration = yaml.safe_load((log / "log.yaml").read_text())
        T = np.array(calibration["cameras"]["front"]["T_vehicle_camera"])
        assert np.degrees(np.arcsin(-T[2, 2])) == pytest.approx(pitch)
        labels = [np.array(Image.open(p)) for p in sorted((log / "gt" / "front").glob("*.png"))]
        sky[pitch] = float(np.mean([(lab == 9).mean() for lab in labels]))  # ours10 sky
    assert sky[36] < 0.5 * sky[6]
