"""`fewshot convert-log rellis` on a generated RELLIS-3D-layout sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.data.images import write_label, write_rgb
from fewshot_seg.mapping.geometry import invert_transform
from fewshot_seg.mapping.logs import LogFolder, read_scan

TRANSFORMS = """os1_cloud_node-pylon_camera_node:
  q: {w: -0.50507811, x: 0.51206185, y: 0.49024953, z: -0.49228464}
  t: {x: -0.13165462, y: 0.03870398, z: -0.17253834}
"""
STAMPS = {0: "1581624652_750", 2: "1581624652_949"}  # frame 1 has no image


@pytest.fixture
def sequence(tmp_path: Path) -> Path:
    seq = tmp_path / "00000"
    rng = np.random.default_rng(0)
    for name in ("os1_cloud_node_kitti_bin", "pylon_camera_node", "pylon_camera_node_label_id"):
        (seq / name).mkdir(parents=True)
    for frame in range(3):
        scan = rng.normal(0, 5, (100, 4)).astype(np.float32)
        scan.tofile(seq / "os1_cloud_node_kitti_bin" / f"{frame:06d}.bin")
    label = np.full((24, 32), 3, dtype=np.uint8)  # grass
    label[:8] = 7  # sky
    label[8:10] = 0  # void -> ignored
    for frame, stamp in STAMPS.items():
        stem = f"frame{frame:06d}-{stamp}"
        write_rgb(seq / "pylon_camera_node" / f"{stem}.jpg", np.zeros((24, 32, 3), np.uint8))
        write_label(seq / "pylon_camera_node_label_id" / f"{stem}.png", label)
    (seq / "camera_info.txt").write_text("30.0 31.0 16.0 12.0\n")
    (seq / "transforms.yaml").write_text(TRANSFORMS)
    poses = np.tile(np.eye(4)[:3].ravel(), (3, 1))
    poses[:, 3] = [0.0, 1.0, 2.0]  # x advances 1 m a scan
    np.savetxt(seq / "poses.txt", poses)
    return seq


def test_convert_rellis_sequence(sequence: Path, tmp_path: Path) -> None:
    dst = tmp_path / "log"
    result = run_cli("convert-log", "rellis", sequence, dst, "--labels-as-semantics")
    assert result.code == 0, result.stderr
    log = LogFolder(dst)
    cam = log.calibration.cameras["pylon_camera_node"]
    np.testing.assert_allclose(cam.K, [[30, 0, 16], [0, 31, 12], [0, 0, 1]])
    assert (cam.width, cam.height) == (32, 24)
    assert cam.dist[0] == pytest.approx(-0.134313)
    # transforms.yaml is the camera pose in the LiDAR frame: its inverse maps LiDAR points
    # into the camera, and the camera looks along the OS1's -x axis.
    np.testing.assert_allclose(cam.T_vehicle_camera[:3, 2], [-1, 0.035, -0.005], atol=0.01)
    assert np.allclose(invert_transform(cam.T_vehicle_camera) @ cam.T_vehicle_camera, np.eye(4))
    stamps = [s.stamp for s in log.iter_scans()]
    assert stamps[0] == 1581624652_750_000_000 and stamps[2] == 1581624652_949_000_000
    assert stamps[1] == pytest.approx((stamps[0] + stamps[2]) / 2, abs=1e6)  # fitted
    poses = pd.read_csv(dst / "poses.csv")
    assert poses["x"].tolist() == [0.0, 1.0, 2.0]
    scans = list(log.iter_scans())
    src = np.fromfile(sequence / "os1_cloud_node_kitti_bin" / "000001.bin", np.float32)
    np.testing.assert_array_equal(read_scan(scans[1].path).ravel(), src)
    sem = np.load(next((dst / "semantics" / "pylon_camera_node").iterdir()))
    assert sem.shape == (6, 24, 32) and sem.dtype == np.float16
    assert sem[5, 0, 0] == 1 and sem[1, 20, 0] == 1  # sky, grass
    assert np.isnan(sem[:, 9]).all()  # void: no measurement
    meta = yaml.safe_load((dst / "log.yaml").read_text())
    assert meta["ontology"] == "offroad6"


@pytest.mark.parametrize(
    ("broken", "fragment"),
    [
        ("poses.txt", "poses.txt"),
        ("transforms.yaml", "transforms.yaml"),
        ("camera_info.txt", "camera_info.txt"),
        ("scan", "truncated"),
    ],
)
def test_convert_rellis_bad_input(
    sequence: Path, tmp_path: Path, broken: str, fragment: str
) -> None:
    if broken == "poses.txt":
        (sequence / "poses.txt").write_text("1 0 0\n")
    elif broken == "transforms.yaml":
        (sequence / "transforms.yaml").write_text("os1_cloud_node-pylon_camera_node: {q: [1\n")
    elif broken == "camera_info.txt":
        (sequence / "camera_info.txt").write_text("30 31\n")
    else:
        scan = sequence / "os1_cloud_node_kitti_bin" / "000002.bin"
        scan.write_bytes(scan.read_bytes()[:-3])
    dst = tmp_path / "log"
    assert_one_line_error(run_cli("convert-log", "rellis", sequence, dst), fragment)
    assert not dst.exists()


def test_convert_rellis_missing_folder(tmp_path: Path) -> None:
    assert_one_line_error(
        run_cli("convert-log", "rellis", tmp_path / "none", tmp_path / "log"), "none"
    )
