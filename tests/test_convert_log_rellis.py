"""`fewshot convert-log rellis` on a generated RELLIS-3D-layout sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.geometry import invert_transform
from fewshot_seg.formats.images import write_label, write_rgb
from fewshot_seg.formats.logs import LogFolder, read_scan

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


def _frame_folder(sequence: Path, root: Path, frame: int = 2) -> Path:
    """The flat layout of one synchronised frame (RELLIS-3D utils/example), from ``sequence``."""
    flat = root / f"sync_frame_{frame:06d}"
    flat.mkdir()
    stem = f"frame{frame:06d}-{STAMPS[frame]}"
    for src in (
        sequence / "os1_cloud_node_kitti_bin" / f"{frame:06d}.bin",
        sequence / "pylon_camera_node" / f"{stem}.jpg",
        sequence / "pylon_camera_node_label_id" / f"{stem}.png",
        sequence / "camera_info.txt",
        sequence / "transforms.yaml",
    ):
        (flat / src.name).write_bytes(src.read_bytes())
    return flat


def test_single_synchronised_frame(sequence: Path, tmp_path: Path) -> None:
    """The release's one-frame example converts as it is: no sequence, no poses.txt."""
    flat = _frame_folder(sequence, tmp_path)
    labels = np.arange(100, dtype=np.uint32) % 2 * 3 | (5 << 16)  # void / grass, instance 5
    labels.tofile(flat / "000002.label")
    dst = tmp_path / "log"
    result = run_cli("convert-log", "rellis", flat, dst, "--labels-as-semantics")
    assert result.code == 0, result.stderr
    log = LogFolder(dst)
    (scan,) = log.iter_scans()
    assert scan.stamp == 1581624652_949_000_000
    poses = pd.read_csv(dst / "poses.csv")
    assert poses[["x", "y", "z", "qx", "qy", "qz"]].abs().to_numpy().max() == 0  # identity
    assert len(list((dst / "semantics" / "pylon_camera_node").iterdir())) == 1
    (stream,) = log.lidar_labels.values()
    assert stream.files[scan.stamp].read_bytes() == labels.tobytes()
    assert log.calibration.lidar_labels.to_dict() == {
        "ontology": "rellis_lidar", "remap": "rellis_lidar",
    }  # fmt: skip


def test_poses_with_one_row_a_scan(sequence: Path, tmp_path: Path) -> None:
    """A poses.txt cut to the frames present (here frames 1 and 2) is read in frame order.

    One that fits neither rule is refused.
    """
    (sequence / "os1_cloud_node_kitti_bin" / "000000.bin").unlink()
    rows = np.tile(np.eye(4)[:3].ravel(), (2, 1))
    rows[:, 3] = [5.0, 6.0]
    np.savetxt(sequence / "poses.txt", rows)
    dst = tmp_path / "log"
    assert run_cli("convert-log", "rellis", sequence, dst).code == 0
    assert pd.read_csv(dst / "poses.csv")["x"].tolist() == [5.0, 6.0]
    np.savetxt(sequence / "poses.txt", rows[:1])
    result = run_cli("convert-log", "rellis", sequence, tmp_path / "log2")
    assert_one_line_error(result, "poses.txt", "1 poses", "2 scans")
    assert not (tmp_path / "log2").exists()


def test_calib_tr_composes_the_poses(sequence: Path, tmp_path: Path) -> None:
    """calib.txt's Tr is applied as the SemanticKITTI tools do: Tr^-1 · pose · Tr."""
    tr = np.array([[0, -1, 0, 0.5], [0, 0, -1, 0], [1, 0, 0, -0.2]], dtype=float)
    (sequence / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nTr: "
                                        + " ".join(map(str, tr.ravel())) + "\n")  # fmt: skip
    dst = tmp_path / "log"
    assert run_cli("convert-log", "rellis", sequence, dst).code == 0
    T = np.vstack([tr, [0, 0, 0, 1]])
    pose = np.eye(4)
    pose[0, 3] = 2.0  # frame 2 of the fixture: x = 2 in camera-0 axes
    expected = np.linalg.inv(T) @ pose @ T
    row = pd.read_csv(dst / "poses.csv").iloc[2]
    np.testing.assert_allclose(row[["x", "y", "z"]].to_numpy(float), expected[:3, 3], atol=1e-9)


@pytest.mark.parametrize("broken", ["count", "id", "orphan"])
def test_bad_point_labels_are_refused(sequence: Path, tmp_path: Path, broken: str) -> None:
    folder = sequence / "os1_cloud_node_semantickitti_label_id"
    folder.mkdir()
    for frame in range(3):
        np.full(100, 3, dtype=np.uint32).tofile(folder / f"{frame:06d}.label")
    bad = folder / "000001.label"
    fragment = {"count": "99 labels, but its scan", "id": "in no row of remap rellis_lidar: 2",
                "orphan": "no scan of frame 7"}[broken]  # fmt: skip
    if broken == "count":
        np.full(99, 3, dtype=np.uint32).tofile(bad)
    elif broken == "id":
        np.r_[np.full(99, 3), 2].astype(np.uint32).tofile(bad)
    else:
        bad = folder / "000007.label"
        np.full(100, 3, dtype=np.uint32).tofile(bad)
    dst = tmp_path / "log"
    assert_one_line_error(run_cli("convert-log", "rellis", sequence, dst), str(bad), fragment)
    assert not dst.exists()


@pytest.mark.parametrize("broken", ["scan", "jpeg", "size"])
def test_files_are_checked_against_their_format_before_the_labels(
    sequence: Path, tmp_path: Path, broken: str
) -> None:
    """Scans and images are checked against their formats, each error naming its file.

    A scan cut by 14 bytes is blamed on the scan (its labels fit the uncut scan), with its
    real size; a JPEG cut short, or of another size than the camera's, on the image.
    """
    folder = sequence / "os1_cloud_node_semantickitti_label_id"
    folder.mkdir()
    for frame in range(3):
        np.full(100, 3, dtype=np.uint32).tofile(folder / f"{frame:06d}.label")
    image = sequence / "pylon_camera_node" / f"frame000002-{STAMPS[2]}.jpg"
    if broken == "scan":
        bad = sequence / "os1_cloud_node_kitti_bin" / "000001.bin"
        bad.write_bytes(bad.read_bytes()[:-14])
        fragment = "truncated scan: 1586 bytes is not a multiple of 16"
    elif broken == "jpeg":
        bad = image
        bad.write_bytes(bad.read_bytes()[:-4])  # its end-of-image marker
        fragment = f"truncated JPEG: {bad.stat().st_size} bytes, without the end-of-image"
    else:
        bad = image
        write_rgb(bad, np.zeros((24, 30, 3), np.uint8))
        fragment = "image is 30x24, but its camera's images are 32x24"
    dst = tmp_path / "log"
    assert_one_line_error(run_cli("convert-log", "rellis", sequence, dst), str(bad), fragment)
    assert not dst.exists()
