"""`fewshot convert-log kitti` on a generated SemanticKITTI-layout sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import assert_one_line_error, run_cli
from lidar_label_logs import (
    CAM2_OFFSET,
    SCANS,
    T0_NS,
    T_CAM0_LIDAR,
    lidar_pose,
    write_kitti_sequence,
)

from fewshot_seg.core.geometry import invert_transform, transform_from_quaternion
from fewshot_seg.formats.logs import LogFolder


@pytest.fixture
def kitti(tmp_path: Path) -> tuple[Path, Path]:
    return write_kitti_sequence(tmp_path / "src")


def test_convert_kitti_sequence(kitti: tuple[Path, Path], tmp_path: Path) -> None:
    seq, config = kitti
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", seq, dst, "--config", config)
    assert result.code == 0, result.stderr
    log = LogFolder(dst)
    camera = log.calibration.cameras["image_2"]
    assert (camera.width, camera.height) == (640, 400) and not camera.dist.any()
    # The camera sits at Tr^-1 · (camera-0 offset): its centre in the LiDAR frame.
    centre = (
        invert_transform(T_CAM0_LIDAR)[:3, :3] @ -CAM2_OFFSET
        + invert_transform(T_CAM0_LIDAR)[:3, 3]
    )
    np.testing.assert_allclose(camera.T_vehicle_camera[:3, 3], centre, atol=1e-9)
    stamps = [s.stamp for s in log.iter_scans()]
    assert stamps == [T0_NS + k * 100_000_000 for k in range(SCANS)]
    # LiDAR poses relative to the first scan, from camera-0 poses: Tr^-1 · pose · Tr.
    poses = pd.read_csv(dst / "poses.csv")
    last = poses.iloc[-1]
    T = transform_from_quaternion(last[["qx", "qy", "qz", "qw"]].to_numpy(float),
                                  last[["x", "y", "z"]].to_numpy(float))  # fmt: skip
    expected = invert_transform(lidar_pose(0)) @ lidar_pose(SCANS - 1)
    np.testing.assert_allclose(T, expected, atol=1e-9)
    (stream,) = log.lidar_labels.values()
    assert len(stream) == SCANS


@pytest.mark.parametrize("broken", ["count", "id", "unnamed", "calib", "times"])
def test_convert_kitti_bad_input(kitti: tuple[Path, Path], tmp_path: Path, broken: str) -> None:
    seq, config = kitti
    label = seq / "labels" / "000001.label"
    where, fragment = str(label), ""
    if broken == "count":
        label.write_bytes(label.read_bytes()[:-4])
        fragment = "labels, but its scan 000001.bin has"
    elif broken == "id":
        ids = np.fromfile(label, "<u4")
        ids[5] = 2  # RELLIS has no class 2
        ids.tofile(label)
        fragment = "in no row of remap rellis: 2"
    elif broken == "unnamed":
        config.write_text("camera: {folder: image_2}\n")
        where, fragment = str(config), "names the ontology"
    elif broken == "calib":
        (seq / "calib.txt").write_text("P2: 1 2 3\n")
        where, fragment = "calib.txt", "line 1"
    else:
        (seq / "times.txt").write_text("0.0\n0.1\n")
        where, fragment = "times.txt", "2 times"
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", seq, dst, "--config", config)
    assert_one_line_error(result, where, fragment)
    assert not dst.exists()


FIXTURE = Path(__file__).parent / "fixtures" / "kitti_pykitti"


def test_calibration_and_poses_as_pykitti_reads_them(tmp_path: Path) -> None:
    """A KITTI-style calib.txt / poses.txt / times.txt is read as pykitti reads it.

    The fixture was made by pykitti 0.3.1, the peer reader of the layout: the camera, its pose
    and the scan poses agree with pykitti's reading, and a LiDAR point lands on the pixel of
    the KITTI definition, P2 · Tr · X.
    """
    import json
    import shutil

    from fewshot_seg.core.geometry import project_points
    from fewshot_seg.formats.images import write_rgb

    expected = json.loads((FIXTURE / "expected.json").read_text())
    seq = tmp_path / "00"
    for name in ("velodyne", "image_2"):
        (seq / name).mkdir(parents=True)
    for name in ("calib.txt", "times.txt", "poses.txt"):
        shutil.copy(FIXTURE / name, seq / name)
    points = np.array([[12.0, 1.5, -0.8, 0.2], [30.0, -4.0, 1.0, 0.1]], dtype=np.float32)
    for frame in range(3):
        points.tofile(seq / "velodyne" / f"{frame:06d}.bin")
        write_rgb(seq / "image_2" / f"{frame:06d}.png", np.zeros((376, 1241, 3), np.uint8))
    config = tmp_path / "kitti.yaml"
    config.write_text("camera: {folder: image_2}\nontology: offroad6\n")
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", seq, dst, "--config", config)
    assert result.code == 0, result.stderr
    log = LogFolder(dst)
    camera = log.calibration.cameras["image_2"]
    np.testing.assert_allclose(camera.K, expected["K_cam2"])
    T_velo_cam2 = np.linalg.inv(np.array(expected["T_cam2_velo"]))
    np.testing.assert_allclose(camera.T_vehicle_camera[:3, :3], T_velo_cam2[:3, :3], atol=1e-9)
    # pykitti takes camera 2's offset as P2[0, 3] / fx alone; the exact K^-1 p differs by
    # the P2[2, 3] term, a few millimetres.
    np.testing.assert_allclose(camera.T_vehicle_camera[:3, 3], T_velo_cam2[:3, 3], atol=5e-3)
    P2 = np.array([float(v) for v in (seq / "calib.txt").read_text().splitlines()[2].split()[1:]])
    Tr = np.array(expected["T_cam0_velo"])
    homogeneous = P2.reshape(3, 4) @ Tr @ np.c_[points[:, :3], np.ones(2)].T
    index, uv = project_points(
        (invert_transform(camera.T_vehicle_camera) @ np.c_[points[:, :3], np.ones(2)].T).T[:, :3],
        camera,
    )
    np.testing.assert_allclose(uv, (homogeneous[:2] / homogeneous[2]).T[index], atol=1e-3)
    # Scan poses: the LiDAR's, relative to the first scan, from pykitti's T_w_cam0.
    poses = [np.array(p) for p in expected["poses"]]
    table = pd.read_csv(dst / "poses.csv")
    for k, row in table.iterrows():
        T = transform_from_quaternion(
            row[["qx", "qy", "qz", "qw"]].to_numpy(float), row[["x", "y", "z"]].to_numpy(float)
        )
        want = np.linalg.inv(poses[0] @ Tr) @ poses[k] @ Tr
        np.testing.assert_allclose(T, want, atol=1e-6)
    stamps = [s.stamp for s in log.iter_scans()]
    assert stamps == [round(t * 1e9) for t in expected["timestamps"]]
