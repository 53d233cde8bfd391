"""`fewshot map` on generated logs: geometry, semantics, output contract, bad input."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import assert_one_line_error, run_cli
from plyfile import PlyData

from fewshot_seg.core.geometry import (
    CameraModel,
    PoseTrack,
    invert_transform,
    make_transform,
    project_points,
)
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.map_folder import read_ply_vertices
from tests.support.world import OBSTACLE, WATER, Scene, write_synthetic_log

VOXEL = 0.2


@pytest.fixture(scope="module")
def two_sensor_log(tmp_path_factory) -> Path:
    """Two lidars, two cameras (front, left), stereo, a moving and turning vehicle."""
    root = tmp_path_factory.mktemp("logs")
    return write_synthetic_log(
        root / "log", scans=6, lidars=("top", "side"), cameras=("front", "left"), stereo=True
    )


@pytest.fixture(scope="module")
def two_sensor_map(two_sensor_log: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("maps") / "map"
    result = run_cli("map", two_sensor_log, "--out", out)
    assert result.code == 0, result.stderr
    assert f"wrote {out}" in result.stdout
    return out


def voxels(path: Path) -> pd.DataFrame:
    return pd.read_parquet(path / "voxels.parquet")


def test_voxels_parquet_contract(two_sensor_map: Path) -> None:
    schema = pq.read_schema(two_sensor_map / "voxels.parquet")
    want = {
        "ix": "int32",
        "iy": "int32",
        "iz": "int32",
        "x": "float",
        "y": "float",
        "z": "float",
        "hits": "uint32",
        "range": "float",
        "class": "int16",
        "confidence": "float",
    }
    # The range rule keeps the class and its confidence only: no conf_<class> columns
    # (map folder version 2; the baselines' maps have them, test_baseline_fusion_runs).
    assert {f.name: str(f.type) for f in schema} == want
    df = voxels(two_sensor_map)
    np.testing.assert_allclose(df["x"], (df["ix"] + 0.5) * VOXEL, atol=1e-5)
    assert (df["hits"] > 0).all()
    assert df[["ix", "iy", "iz"]].duplicated().sum() == 0
    unseen = df["class"] == -1
    assert df.loc[unseen, "range"].isna().all() and df.loc[~unseen, "range"].notna().all()
    assert df.loc[unseen, "confidence"].isna().all()
    assert df.loc[~unseen, "confidence"].between(1 / 6, 1).all()  # an argmax of 6 classes


def test_map_classes_agree_with_the_world(two_sensor_map: Path) -> None:
    df = voxels(two_sensor_map)
    truth = Scene().voxel_classes(df[["x", "y", "z"]].to_numpy(float), VOXEL)
    seen = (df["class"] >= 0).to_numpy() & (truth >= 0)
    assert seen.sum() > 1000
    assert (df["class"].to_numpy()[seen] == truth[seen]).mean() > 0.9
    box = truth == OBSTACLE
    # 80x60 pixels: a pixel spans ~15 cm at the box, so its edges bleed into sky and grass.
    assert (df["class"].to_numpy()[box & seen] == OBSTACLE).mean() > 0.8


def test_points_no_camera_sees_keep_geometry(two_sensor_map: Path) -> None:
    df = voxels(two_sensor_map)
    # Cameras look ahead and to the left: the ground behind the vehicle has no semantics.
    behind = df[(df["x"] < -3) & (df["y"].abs() < 3) & (df["z"].abs() < 0.2)]
    assert len(behind) > 100
    assert (behind["class"] == -1).all() and (behind["hits"] > 0).all()


def test_stereo_water_lies_on_the_fitted_plane(two_sensor_map: Path) -> None:
    meta = yaml.safe_load((two_sensor_map / "map.yaml").read_text())
    plane = meta["water_plane"]
    assert plane is not None and plane["inliers"] > 50
    np.testing.assert_allclose(plane["normal"], [0, 0, 1], atol=0.01)
    assert abs(plane["offset"]) < 0.02
    df = voxels(two_sensor_map)
    water = df[df["class"] == WATER]
    assert len(water) > 20
    # On the surface (the voxel above or below z = 0), never at the LiDAR's mirror image
    # 0.5 m below it, and within the puddle's extent.
    assert water["iz"].isin([-1, 0]).all()
    scene = Scene()
    assert water["x"].between(scene.water_min[0] - VOXEL, scene.water_max[0] + VOXEL).all()
    assert meta["points"]["dropped_water_lidar"] > 0


def test_map_yaml_ply_and_bev(two_sensor_map: Path) -> None:
    meta = yaml.safe_load((two_sensor_map / "map.yaml").read_text())
    assert meta["voxel_size"] == VOXEL and meta["fusion"] == "range"
    assert meta["ontology"] == "offroad6"
    assert meta["frames"]["per_lidar"] == {"top": 6, "side": 6}
    assert meta["frames"]["camera_frames"] == 12
    df = voxels(two_sensor_map)
    assert meta["voxels"] == len(df)
    from PIL import Image

    with Image.open(two_sensor_map / "bev.png") as im:
        assert im.mode == "RGB" and im.width > 150
    o3d = pytest.importorskip("open3d")
    cloud = o3d.io.read_point_cloud(str(two_sensor_map / "map.ply"))
    assert len(cloud.points) == len(df) and cloud.has_colors()


def test_map_ply_as_plyfile_reads_it(two_sensor_map: Path) -> None:
    # map.ply read by plyfile (not the project's reader), against voxels.parquet read by
    # pandas: docs/formats.md's properties, one vertex per voxel row in the table's order.
    path = two_sensor_map / "map.ply"
    ply = PlyData.read(str(path))
    assert not ply.text and ply.byte_order == "<"  # format binary_little_endian 1.0
    offroad6 = load_ontology("offroad6")
    assert ply.comments == [
        f"fewshot-seg semantic voxel map, ontology offroad6, classes {' '.join(offroad6.classes)}"
    ]
    assert [e.name for e in ply.elements] == ["vertex"]
    vertex = ply["vertex"]
    properties = [(p.name, p.val_dtype) for p in vertex.properties]
    assert properties == [  # float x y z, uchar red green blue, short class
        ("x", "f4"), ("y", "f4"), ("z", "f4"),
        ("red", "u1"), ("green", "u1"), ("blue", "u1"),
        ("class", "i2"),
    ]  # fmt: skip
    df = voxels(two_sensor_map)
    assert vertex.count == len(df) > 1000
    header = path.read_bytes().index(b"end_header\n") + len(b"end_header\n")
    assert path.stat().st_size == header + len(df) * (3 * 4 + 3 + 2)  # nothing after them
    for axis in "xyz":
        np.testing.assert_array_equal(vertex[axis], df[axis].to_numpy(np.float32))
    np.testing.assert_array_equal(vertex["class"], df["class"].to_numpy(np.int16))
    colours = np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1)
    cls = df["class"].to_numpy()
    assert (cls == -1).any() and (cls >= 0).any()
    np.testing.assert_array_equal(colours[cls == -1], 128)  # grey without semantics
    np.testing.assert_array_equal(colours[cls >= 0], np.asarray(offroad6.colors)[cls[cls >= 0]])
    # The project's own PLY reader (public API) reads what plyfile reads.
    ours = read_ply_vertices(path)
    assert ours.dtype.names == tuple(p.name for p in vertex.properties)
    for name in ours.dtype.names:
        np.testing.assert_array_equal(ours[name], vertex[name])


def test_pose_interpolation_slerp() -> None:
    quats = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    track = PoseTrack(np.array([0, 10**9]), np.array([[0, 0, 0], [2.0, 4, 0]]), quats)
    mid = track.at(5 * 10**8)
    np.testing.assert_allclose(mid[:3, 3], [1, 2, 0])
    yaw = np.arctan2(mid[1, 0], mid[0, 0])
    assert yaw == pytest.approx(np.pi / 4)
    assert not track.covers(2 * 10**9)


def test_scans_use_interpolated_poses(two_sensor_log: Path) -> None:
    from fewshot_seg.formats.logs import LogFolder
    from tests.support.world import vehicle_pose

    log = LogFolder(two_sensor_log)
    scans = list(log.iter_scans())
    assert [s.lidar for s in scans[:2]] == ["top", "side"]
    assert not set(s.stamp for s in scans) & set(log.poses.stamps.tolist())
    t0 = scans[0].stamp
    for scan in scans:
        want = vehicle_pose((scan.stamp - t0) * 1e-9, 2.0, 0.1)
        got = log.poses.at(scan.stamp)
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=1e-3)
        np.testing.assert_allclose(got[:3, :3], want[:3, :3], atol=1e-6)
        # The nearest pose alone would be 0.1 m off: interpolation is doing the work.
        nearest = log.poses.stamps[np.argmin(np.abs(log.poses.stamps - scan.stamp))]
        assert np.linalg.norm(log.poses.at(nearest)[:3, 3] - want[:3, 3]) > 0.05


def test_projection_drops_points_behind_and_far_outside() -> None:
    camera = CameraModel(
        "c",
        100,
        80,
        np.array([[50.0, 0, 50], [0, 50, 40], [0, 0, 1]]),
        np.array([-0.3, 0.1, 0, 0, 0]),
        np.eye(4),
    )
    points = np.array([[0, 0, 5.0], [0, 0, -5.0], [40, 0, 1.0], [0.5, 0.3, 2.0]])
    index, uv = project_points(points, camera)
    # Behind the camera and far outside the view (where the distortion polynomial would
    # fold the point back into the image) are both rejected.
    assert index.tolist() == [0, 3]
    np.testing.assert_allclose(uv[0], [50, 40])


def test_window_flush_gives_the_same_map(two_sensor_log: Path, tmp_path: Path) -> None:
    full, windowed = tmp_path / "full", tmp_path / "windowed"
    assert run_cli("map", two_sensor_log, "--out", full, "--window", "0").code == 0
    assert run_cli("map", two_sensor_log, "--out", windowed, "--window", "8").code == 0
    meta = yaml.safe_load((windowed / "map.yaml").read_text())
    assert meta["tiles_flushed"] > 0
    pd.testing.assert_frame_equal(voxels(full), voxels(windowed))
    assert not list(windowed.glob(".tiles*"))


def test_semantic_range_keeps_the_geometry_and_drops_far_classes(
    two_sensor_log: Path, two_sensor_map: Path, tmp_path: Path
) -> None:
    near = tmp_path / "near"
    result = run_cli("map", two_sensor_log, "--out", near, "--semantic-range", "6")
    assert result.code == 0, result.stderr
    full, limited = voxels(two_sensor_map), voxels(near)
    keys = ["ix", "iy", "iz"]
    both = full.merge(limited, on=keys, how="left", suffixes=("", "_near"), indicator=True)
    # The LiDAR geometry stays; only stereo water points beyond 6 m, which exist for their
    # class alone, are gone.
    gone = both["_merge"] == "left_only"
    assert len(limited) == (~gone).sum() and gone.sum() > 0
    assert (both.loc[gone, "class"] == WATER).all() and (both.loc[gone, "range"] > 6).all()
    kept = both[~gone]
    assert (kept.loc[kept["class_near"] >= 0, "range_near"] <= 6 + 1e-4).all()
    # Range fusion keeps the closest measurement: where it was within 6 m the class is the
    # same; where it was farther the voxel has geometry but no class.
    close, far = kept["range"] <= 6, kept["range"] > 6
    assert close.sum() > 100 and far.sum() > 100
    np.testing.assert_array_equal(kept.loc[close, "class_near"], kept.loc[close, "class"])
    assert (kept.loc[far, "class_near"] == -1).all()
    assert yaml.safe_load((near / "map.yaml").read_text())["semantic_range"] == 6.0
    assert yaml.safe_load((two_sensor_map / "map.yaml").read_text())["semantic_range"] is None


@pytest.mark.parametrize("method", ["bayes", "vote", "average"])
def test_baseline_fusion_runs(two_sensor_log: Path, tmp_path: Path, method: str) -> None:
    out = tmp_path / method
    result = run_cli("map", two_sensor_log, "--out", out, "--fusion", method)
    assert result.code == 0, result.stderr
    df = voxels(out)
    seen = df["class"] >= 0
    np.testing.assert_allclose(df.loc[seen].filter(like="conf_").sum(axis=1), 1, atol=1e-4)
    assert yaml.safe_load((out / "map.yaml").read_text())["fusion"] == method


def _tiny_checkpoint(path: Path) -> Path:
    import torch

    from fewshot_seg import model as model_mod

    torch.manual_seed(0)
    config = model_mod.SegmenterConfig(
        encoder="vit_tiny_patch16_224",
        n_cls=6,
        image_size=(48, 80),
        encoder_kwargs={"embed_dim": 32, "depth": 1, "num_heads": 1, "patch_size": 16},
        decoder_layers=1,
        decoder_heads=1,
    )
    return model_mod.save_checkpoint(model_mod.build_model(config), path)


def test_checkpoint_segments_the_images(tmp_path: Path) -> None:
    ckpt = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    out = tmp_path / "map"
    result = run_cli("map", log, "--out", out, "--checkpoint", ckpt)
    assert result.code == 0, result.stderr
    meta = yaml.safe_load((out / "map.yaml").read_text())
    assert meta["semantics"] == str(ckpt) and meta["frames"]["camera_frames"] == 2
    assert meta["semantic_voxels"] > 0
    assert meta["semantics_source"] == "model"


def test_checkpoint_is_used_even_when_the_log_has_semantics(tmp_path: Path) -> None:
    """Issue 18 item 6.

    --checkpoint is no longer silently ignored on a log with semantics/: the map is the one of
    the same log without semantics/, and map.yaml and the summary line say so; --semantics log
    keeps the log's and refuses the contradicting checkpoint.
    """
    ckpt = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    with_sem = write_synthetic_log(tmp_path / "with", scans=2)
    without = write_synthetic_log(tmp_path / "without", scans=2, semantics=False)
    maps = {}
    for name, log in (("with", with_sem), ("without", without)):
        maps[name] = tmp_path / f"map_{name}"
        result = run_cli("map", log, "--out", maps[name], "--checkpoint", ckpt)
        assert result.code == 0, result.stderr
        assert f"semantics from the model {ckpt}" in result.stdout
    pd.testing.assert_frame_equal(voxels(maps["with"]), voxels(maps["without"]))
    meta = yaml.safe_load((maps["with"] / "map.yaml").read_text())
    assert meta["semantics_source"] == "model" and meta["semantics"] == str(ckpt)
    from_log = tmp_path / "map_log"
    result = run_cli("map", with_sem, "--out", from_log, "--semantics", "log")
    assert result.code == 0 and "semantics from the log's semantics/" in result.stdout
    assert yaml.safe_load((from_log / "map.yaml").read_text())["semantics"] == "semantics/"
    assert not voxels(from_log).equals(voxels(maps["with"]))
    bad = [
        (with_sem, ["--semantics", "log", "--checkpoint", ckpt], ["--semantics", "conflicts"]),
        (with_sem, ["--semantics", "model"], ["--semantics", "needs --checkpoint"]),
        (without, ["--semantics", "log"], ["semantics", "no such folder"]),
        (with_sem, ["--semantics", "best"], ["--semantics", "unknown"]),
        (with_sem, ["--scale", "40x30"], ["--scale", "give a checkpoint"]),
    ]
    for log, extra, fragments in bad:
        _assert_bad(log, tmp_path / "refused", *fragments, extra=tuple(map(str, extra)))


def test_scale_resizes_the_images_for_the_checkpoint(tmp_path: Path) -> None:
    """`map --scale WxH` as eval / predict.

    The model sees the resized image, and the probabilities are projected at their own size
    (recorded in map.yaml).
    """
    ckpt = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    full, small = tmp_path / "full", tmp_path / "small"
    assert run_cli("map", log, "--out", full, "--checkpoint", ckpt).code == 0
    result = run_cli("map", log, "--out", small, "--checkpoint", ckpt, "--scale", "32x16")
    assert result.code == 0, result.stderr
    assert yaml.safe_load((small / "map.yaml").read_text())["scale"] == [32, 16]
    assert not voxels(full).equals(voxels(small))
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.mapping.semantics import ModelSemantics

    folder = LogFolder(log)
    stamp = int(folder.cameras["front"].stamps[0])
    for scale, shape in [(None, (6, 60, 80)), ((32, 16), (6, 16, 32))]:
        source = ModelSemantics(folder, ckpt, 6, 10**8, "cpu", scale)
        assert source._load([("front", stamp)])[0].shape == shape
    # map-eval rebuilds a compared map as the map was made: at the recorded scale.
    from fewshot_seg.mapping.map_voxels import rebuild_map

    meta = yaml.safe_load((small / "map.yaml").read_text())
    rebuilt = rebuild_map(log, meta, method=meta["fusion"]).sort_values(["ix", "iy", "iz"])
    made = voxels(small)[["ix", "iy", "iz", "class"]].sort_values(["ix", "iy", "iz"])
    assert (
        rebuilt[["ix", "iy", "iz", "class"]]
        .reset_index(drop=True)
        .equals(made.reset_index(drop=True))
    )


def _shift_poses(log: Path, change) -> None:
    poses = pd.read_csv(log / "poses.csv")
    poses["stamp_ns"] = change(poses["stamp_ns"])
    poses.to_csv(log / "poses.csv", index=False)


def test_a_map_of_no_scan_is_refused_with_the_stamps(small_log: Path, tmp_path: Path) -> None:
    """Issue 18 item 7.

    Poses stamped in milliseconds put every scan outside the pose track: exit 2 with the first /
    last stamps of both (it used to write an empty map and exit 0).
    """
    _shift_poses(small_log, lambda s: s // 10**6)
    scans = sorted(int(p.stem) for p in (small_log / "lidar" / "top").iterdir())
    poses = pd.read_csv(small_log / "poses.csv")["stamp_ns"]
    _assert_bad(
        small_log, tmp_path / "out", "poses.csv", "no scan lies within the pose track",
        f"scans {scans[0]}..{scans[-1]} ns", f"poses {poses.min()}..{poses.max()} ns",
        "look like milliseconds",
    )  # fmt: skip


def test_many_scans_outside_the_pose_track_warn(tmp_path: Path) -> None:
    """Issue 18 item 7: over 10 % of scans skipped is a one-line warning (the map is made)."""
    log = write_synthetic_log(tmp_path / "log", scans=6, images=False)
    scans = sorted(int(p.stem) for p in (log / "lidar" / "top").iterdir())
    poses = pd.read_csv(log / "poses.csv")
    keep = poses["stamp_ns"] <= (scans[3] + scans[4]) // 2  # the track ends after scan 3
    poses[keep].to_csv(log / "poses.csv", index=False)  # scans 4 and 5 are off it
    result = run_cli("map", log, "--out", tmp_path / "map")
    assert result.code == 0, result.stderr
    assert result.stderr.splitlines() == [
        line for line in result.stderr.splitlines() if line.startswith("warning: ")
    ]
    assert "2 of 6 scans (33%) lie outside the pose track" in result.stderr
    meta = yaml.safe_load((tmp_path / "map" / "map.yaml").read_text())
    assert meta["frames"]["scans_without_pose"] == 2 and meta["frames"]["scans_fused"] == 4
    quiet = write_synthetic_log(tmp_path / "quiet", scans=6, images=False)
    assert "warning" not in run_cli("map", quiet, "--out", tmp_path / "quiet_map").stderr


# Bad input (docs/cli.md, "Errors and exit codes"): exit 2, one line naming the file, nothing
# left behind.


@pytest.fixture
def small_log(tmp_path: Path) -> Path:
    return write_synthetic_log(tmp_path / "log", scans=2, images=False)


def _assert_bad(log: Path, out: Path, *fragments: str, extra: tuple[str, ...] = ()) -> None:
    result = run_cli("map", log, "--out", out, *extra)
    assert_one_line_error(result, *fragments)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")]


def test_bad_truncated_scan(small_log: Path, tmp_path: Path) -> None:
    scan = sorted((small_log / "lidar" / "top").iterdir())[1]
    scan.write_bytes(scan.read_bytes()[:-6])
    _assert_bad(small_log, tmp_path / "out", str(scan), "truncated")


def test_bad_camera_without_k(small_log: Path, tmp_path: Path) -> None:
    data = yaml.safe_load((small_log / "log.yaml").read_text())
    del data["cameras"]["front"]["K"]
    (small_log / "log.yaml").write_text(yaml.safe_dump(data))
    _assert_bad(small_log, tmp_path / "out", "log.yaml", "front", "K")


def test_bad_nan_pose(small_log: Path, tmp_path: Path) -> None:
    poses = pd.read_csv(small_log / "poses.csv")
    poses.loc[1, "qx"] = np.nan
    poses.to_csv(small_log / "poses.csv", index=False)
    _assert_bad(small_log, tmp_path / "out", "poses.csv", "non-finite")


def test_bad_malformed_yaml(small_log: Path, tmp_path: Path) -> None:
    (small_log / "log.yaml").write_text("cameras: [front\n  K: {")
    _assert_bad(small_log, tmp_path / "out", "log.yaml", "malformed YAML")


@pytest.mark.parametrize("missing", ["lidar", "poses.csv", "lidar/top"])
def test_bad_missing_parts(small_log: Path, tmp_path: Path, missing: str) -> None:
    target = small_log / missing
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    _assert_bad(small_log, tmp_path / "out", missing)


def test_bad_semantics_shape(small_log: Path, tmp_path: Path) -> None:
    sem = sorted((small_log / "semantics" / "front").iterdir())[0]
    np.save(sem, np.zeros((3, 4, 4), np.float16))
    _assert_bad(small_log, tmp_path / "out", str(sem), "C=6")


def test_bad_options(small_log: Path, tmp_path: Path) -> None:
    _assert_bad(small_log, tmp_path / "out", "--fusion", "median", extra=("--fusion", "median"))
    _assert_bad(small_log, tmp_path / "out", "--voxel-size", extra=("--voxel-size", "0"))
    _assert_bad(small_log, tmp_path / "out", "--semantic-range", extra=("--semantic-range", "-1"))
    _assert_bad(tmp_path / "nope", tmp_path / "out", "nope", "no such log folder")


def test_bad_transform(small_log: Path, tmp_path: Path) -> None:
    data = yaml.safe_load((small_log / "log.yaml").read_text())
    data["lidars"]["top"]["T_vehicle_lidar"] = (2 * np.eye(4)).tolist()
    (small_log / "log.yaml").write_text(yaml.safe_dump(data))
    _assert_bad(small_log, tmp_path / "out", "log.yaml", "rigid")


def test_inverse_of_camera_pose_projects() -> None:
    T = make_transform(np.eye(3), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)


def test_compiled_projection_matches_opencv() -> None:
    from fewshot_seg.core.geometry import pixel_indices, project_to_pixels

    rng = np.random.default_rng(0)
    camera = CameraModel(
        "c",
        640,
        400,
        np.array([[500.0, 0, 320], [0, 500, 200], [0, 0, 1]]),
        np.array([-0.13, -0.03, 0.002, 0.0008, 0.01]),
        np.eye(4),
    )
    points = rng.uniform([-20, -10, -5], [20, 10, 30], (20000, 3))
    T = make_transform(np.eye(3), [0.3, -0.2, 0.1])
    in_camera = points @ T[:3, :3].T + T[:3, 3]
    index, uv = project_points(in_camera, camera)
    # The semantics at half size.
    rows, cols = pixel_indices(uv, width=320, height=200, scale_x=0.5, scale_y=0.5)
    got = project_to_pixels(points, T, camera, sem_size=(320, 200))
    assert len(index) > 1000
    assert (np.diff(got[0]) > 0).all()  # in the points' order, as project_points gives them

    # The two compute the same values in another order (numba against OpenCV and BLAS), equal
    # within float64 rounding (~1e-12). A point within tol of an edge of the decisions (the
    # depth limit, the field-of-view margin, a semantics pixel's edge, of which the image's
    # border is one) may fall either way: it is not compared.
    import cv2

    tol = 1e-6

    def near_edge(values, edges):
        return np.any([np.abs(values - edge) <= tol for edge in edges], axis=0)

    def near_integer(values):
        return np.abs(values - np.round(values)) <= tol

    z = in_camera[:, 2]
    front = z > 0.1
    u0 = 500 * in_camera[:, 0] / np.where(front, z, 1) + 320
    v0 = 500 * in_camera[:, 1] / np.where(front, z, 1) + 200
    fov = near_edge(u0, [-160, 800]) | near_edge(v0, [-100, 500])
    inside = front & (u0 > -160) & (u0 < 800) & (v0 > -100) & (v0 < 500)
    all_uv = cv2.projectPoints(in_camera, np.zeros(3), np.zeros(3), camera.K, camera.dist)[0]
    edge = near_integer((all_uv.reshape(-1, 2) + 0.5) * 0.5).any(axis=1)
    tie = near_edge(z, [0.1]) | (front & fov) | (inside & edge)
    assert tie.mean() <= 0.01, f"{tie.sum()} of {len(tie)} points are near-ties"

    def pixel_of_point(index, rows, cols):
        """(N, 2) (row, col) of each point, -1 where it is not in the image."""
        table = np.full((len(points), 2), -1)
        table[index, 0], table[index, 1] = rows, cols
        return table

    differ = (pixel_of_point(*got) != pixel_of_point(index, rows, cols)).any(axis=1)
    assert not (differ & ~tie).any(), (
        f"{(differ & ~tie).sum()} of {(~tie).sum()} decisive points differ "
        f"({tie.sum()} near-ties not compared), e.g. point {np.flatnonzero(differ & ~tie)[0]}"
    )


def test_first_camera_wins_and_nan_falls_through(tmp_path: Path) -> None:
    # Two cameras on the same mount: "front" (true classes) and "twin" (all vegetation,
    # a class absent from the world). Where front measures, it wins; where its semantics
    # are NaN (its left half), the twin's measurement is used.
    log = write_synthetic_log(tmp_path / "log", scans=2, cameras=("front", "twin"), images=False)
    data = yaml.safe_load((log / "log.yaml").read_text())
    data["cameras"]["twin"] = data["cameras"]["front"]
    (log / "log.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    for path in (log / "semantics" / "twin").iterdir():
        sem = np.full((6, 60, 80), 0.02, np.float16)
        sem[2] = 0.9
        np.save(path, sem)
    assert run_cli("map", log, "--out", tmp_path / "a").code == 0
    first = voxels(tmp_path / "a")
    assert (first["class"] >= 0).sum() > 100 and not (first["class"] == 2).any()
    for path in (log / "semantics" / "front").iterdir():
        sem = np.load(path)
        sem[:, :, :40] = np.nan
        np.save(path, sem)
    assert run_cli("map", log, "--out", tmp_path / "b").code == 0
    second = voxels(tmp_path / "b")
    vegetation = second["class"] == 2
    assert vegetation.sum() > 50 and (second["class"] >= 0).sum() > vegetation.sum()
    # Front's left half sees the +y side of the vehicle.
    assert (second.loc[vegetation, "y"] > -0.5).mean() > 0.95


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_sample_semantics_reads_float16_bits_exactly(dtype) -> None:
    from fewshot_seg.core.geometry import sample_semantics

    rng = np.random.default_rng(0)
    sem = rng.random((6, 5, 7)).astype(dtype)
    sem[2, 1, 1] = np.nan
    sem[0, 0, 0], sem[1, 0, 0], sem[3, 4, 6] = -0.0, 6e-8, 1e-5  # signed zero, subnormals
    index = np.arange(35)
    rows, cols = index // 7, index % 7
    probs = np.zeros((40, 6), np.float32)
    measured = np.zeros(40, bool)
    sample_semantics(sem, index, rows, cols, probs, measured)
    np.testing.assert_array_equal(probs[:35], sem[:, rows, cols].T.astype(np.float32))
    assert measured.sum() == 34 and not measured[8] and (probs[35:] == 0).all()


def test_rerun_recording(small_log: Path, tmp_path: Path) -> None:
    """The .rrd read back by Rerun's own reader: the map's voxels, classes and colours."""
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    rrd = tmp_path / "map.rrd"
    result = run_cli("map", small_log, "--out", tmp_path / "map", "--rerun", rrd)
    assert result.code == 0, result.stderr
    reader = RrdReader(rrd)
    assert [entry.application_id for entry in reader.recordings()] == ["fewshot_map"]
    columns = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            columns[(chunk.entity_path, name)] = batch.column(name).to_pylist()[0]
    df = voxels(tmp_path / "map")
    positions = np.asarray(columns[("/map/voxels", "Points3D:positions")], np.float32)
    np.testing.assert_array_equal(positions, df[["x", "y", "z"]].to_numpy(np.float32))
    cls = df["class"].to_numpy()
    ids = np.asarray(columns[("/map/voxels", "Points3D:class_ids")])
    assert (cls == -1).any() and (cls >= 0).any()
    np.testing.assert_array_equal(ids[cls >= 0], cls[cls >= 0])
    assert (ids[cls < 0] == 65535).all()  # no wrapped -1: the "no semantics" id
    # Colours as 0xRRGGBBAA, the ontology's (grey without semantics), opaque.
    rgba = np.asarray(columns[("/map/voxels", "Points3D:colors")], np.uint64)
    rgb = np.stack([(rgba >> s) & 0xFF for s in (24, 16, 8)], axis=1)
    ontology = load_ontology("offroad6")
    np.testing.assert_array_equal(rgb[cls >= 0], np.asarray(ontology.colors)[cls[cls >= 0]])
    np.testing.assert_array_equal(rgb[cls < 0], 128)
    assert ((rgba & 0xFF) == 255).all()
    labels = {
        entry["class_id"]: entry["class_description"]["info"]["label"]
        for entry in columns[("/map", "AnnotationContext:context")][0]  # one context of a batch
    }
    assert labels == {**dict(enumerate(ontology.classes)), 65535: "no semantics"}
    assert columns[("/map/voxels", "Points3D:radii")] == [pytest.approx(0.1)]  # half a voxel


def test_bev_has_metric_axes_a_scale_bar_and_the_vehicle_track(tmp_path: Path) -> None:
    """Issue 18.

    bev.png places the vehicle track where the poses are (the same grid as the voxels), and its
    scale bar and ticks are 1 / 2 / 5 x 10^k metres.
    """
    from PIL import Image

    from fewshot_seg.core.ontology import load_ontology
    from fewshot_seg.formats import top_view as export

    ontology = load_ontology("offroad6")
    voxel = 0.5
    ix, iy = np.meshgrid(np.arange(-40, 60), np.arange(-20, 30), indexing="ij")
    index = np.stack([ix.ravel(), iy.ravel(), np.zeros(ix.size, int)], axis=1)
    cls = np.where(index[:, 0] < 0, 0, 1).astype(np.int16)  # ground west of x = 0, grass east
    track = np.array([[-15.0, -5.0], [0.0, 0.0], [20.0, 10.0]])
    path = tmp_path / "bev.png"
    export.write_bev(path, index, cls, ontology=ontology, voxel_size=voxel, track=track)
    picture = np.asarray(Image.open(path).convert("RGB"))
    grid = export.bev_grid(index, voxel)
    zoom = max(1, 256 // max(grid.height, grid.width))
    view = picture[20 : 20 + grid.height * zoom, 56 : 56 + grid.width * zoom]
    # The view is the top view; the voxel at world (x, y) is at grid.to_pixels((x, y)).
    col, row = (grid.to_pixels(np.array([[-10.0, 5.0]]))[0] * zoom).astype(int)
    assert tuple(view[row, col]) == tuple(ontology.colors[0])
    col, row = (grid.to_pixels(np.array([[10.0, -8.0]]))[0] * zoom).astype(int)
    assert tuple(view[row, col]) == tuple(ontology.colors[1])
    # The track passes through every pose (black), and the start has its circle.
    for x, y in [(0.0, 0.0), (10.0, 5.0), (-7.5, -2.5)]:
        col, row = np.round(grid.to_pixels(np.array([[x, y]]))[0] * zoom).astype(int)
        patch = view[row - 1 : row + 2, col - 1 : col + 2]
        assert (patch == export.TRACK_COLOUR).all(-1).any(), (x, y)
    assert [export.nice_length(v) for v in (0.7, 1.0, 3.9, 12.5, 99.0)] == [
        0.5, 1.0, 2.0, 10.0, 50.0,
    ]  # fmt: skip
    # Below the view: the ticks' labels and the scale bar (a black bar).
    below = picture[20 + grid.height * zoom + 20 :, 56:]
    assert (below == 0).all(-1).sum(axis=1).max() >= 40


def test_the_cameras_of_one_scan_time_go_through_the_model_in_one_batch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fewshot_seg.mapping import semantics

    ckpt = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    log = write_synthetic_log(
        tmp_path / "log", scans=3, cameras=("front", "left"), lidars=("top", "side"),
        semantics=False,
    )  # fmt: skip
    batches: list[int] = []
    segment = semantics.ModelSemantics._segment  # the forward passes, past the kept frames

    def counted(self, requests):  # noqa: ANN001, ANN202
        batches.append(len(requests))
        return segment(self, requests)

    monkeypatch.setattr(semantics.ModelSemantics, "_segment", counted)
    out = tmp_path / "map"
    assert run_cli("map", log, "--out", out, "--checkpoint", ckpt).code == 0
    # One forward of both cameras per scan time, whichever of the two lidars asks first.
    assert batches == [2, 2, 2]


def test_a_second_map_of_a_log_by_the_same_model_segments_nothing_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The process keeps a model's frame probabilities for the next map of the same log.

    map-eval rebuilds a map scan by scan and once per compared rule, the demo maps a drive by
    two rules: the second build runs no forward pass and gets the same (read-only) arrays; a
    checkpoint written again, or another size, is segmented anew.
    """
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.mapping import semantics
    from fewshot_seg.mapping.semantics import ModelSemantics

    monkeypatch.setattr(semantics, "_segmented", semantics.OrderedDict())
    ckpt = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    folder = LogFolder(write_synthetic_log(tmp_path / "log", scans=2, semantics=False))
    frames = [("front", int(s)) for s in folder.cameras["front"].stamps[:2]]
    forwards = []

    def counted(scale, frames):
        source = ModelSemantics(folder, ckpt, 6, 10**8, "cpu", scale)
        source.model.register_forward_hook(lambda *_: forwards.append(1))
        return source._load(frames)

    first = counted(None, frames)
    assert len(forwards) == 1  # the two frames in one batch
    again = counted(None, frames)
    assert len(forwards) == 1
    assert all(a is b for a, b in zip(first, again, strict=True))
    assert not first[0].flags.writeable
    counted((32, 16), frames[:1])  # another size is another segmentation
    assert len(forwards) == 2
    before = ckpt.stat().st_mtime_ns
    _tiny_checkpoint(ckpt)  # the same path written again
    os.utime(ckpt, ns=(before + 10**9, before + 10**9))  # on a file system of coarse times too
    again = counted(None, frames[:1])
    assert len(forwards) == 3
    # The same weights: the same probabilities, to float16 and to a batch of one's rounding.
    np.testing.assert_allclose(again[0].astype(np.float32), first[0], atol=2e-3)
    # A run folder is keyed by the file load_model reads: replacing it is another model.
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(ckpt, run / "checkpoints" / "best.safetensors")
    shutil.copy(ckpt.with_suffix(".yaml"), run / "checkpoints" / "best.yaml")
    by_run = ModelSemantics(folder, run, 6, 10**8, "cpu", [32, 16])  # a list as the size
    by_run._load(frames[:1])
    kept = len(semantics._segmented)
    (run / "checkpoints" / "best.safetensors").unlink()
    shutil.copy(ckpt, run / "checkpoints" / "best.safetensors")  # a new inode
    ModelSemantics(folder, run, 6, 10**8, "cpu", (32, 16))._load(frames[:1])
    assert len(semantics._segmented) == kept + 1
    # The bound drops the least recently used: frame 0, read again, stays; frame 1 goes.
    semantics.forget_segmented()
    counted(None, frames)
    key0, key1 = list(semantics._segmented)
    counted(None, frames[:1])  # a hit
    monkeypatch.setattr(semantics, "SEGMENTED_BYTES", 2 * first[0].nbytes)  # two frames
    semantics._remember(("another",), first[0].copy())
    assert list(semantics._segmented) == [key0, ("another",)]


def test_the_library_maps_at_the_size_the_checkpoint_was_validated_at(tmp_path: Path) -> None:
    """``MapOptions.scale`` None with a checkpoint: its validation size, as ``fewshot map``."""
    from fewshot_seg.mapping.build_map import MapOptions, build_map
    from fewshot_seg.model import load_model, save_checkpoint
    from fewshot_seg.model.io import CheckpointScale

    plain = _tiny_checkpoint(tmp_path / "tiny.safetensors")
    recorded = save_checkpoint(
        load_model(plain), tmp_path / "at32.safetensors", scale=CheckpointScale(None, (32, 16))
    )
    log = write_synthetic_log(tmp_path / "log", scans=2, semantics=False)
    cases = [(plain, None, None), (recorded, None, [32, 16]), (recorded, (48, 24), [48, 24])]
    for index, (checkpoint, scale, want) in enumerate(cases):
        out = tmp_path / f"map{index}"
        build_map(log, out, MapOptions(checkpoint=checkpoint, scale=scale, device="cpu"))
        assert yaml.safe_load((out / "map.yaml").read_text())["scale"] == want, index
