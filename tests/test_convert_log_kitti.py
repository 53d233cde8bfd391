"""`fewshot convert-log kitti` on a generated SemanticKITTI-layout sequence."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli, tree_digest
from lidar_label_logs import (
    CAM2_OFFSET,
    SCANS,
    T0_NS,
    T_CAM0_LIDAR,
    lidar_pose,
    write_kitti_sequence,
)

from fewshot_seg.core.geometry import invert_transform, transform_from_quaternion
from fewshot_seg.formats.logs import LogFolder, read_scan
from tests.support.remap_tables import OB, SEMANTIC_KITTI_TABLE, X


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
        fragment = "in no row of remap rellis_lidar: 2"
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


# The SemanticKITTI fixture: a sequence written from the dataset's specification, and its
# reading by semantic-kitti-api (tests/fixtures/semantic_kitti/make_fixture.py).
SEMANTIC_KITTI = Path(__file__).parent / "fixtures" / "semantic_kitti"


@pytest.fixture
def semantic_kitti(tmp_path: Path) -> Path:
    """A copy of the fixture's sequence (tests damage it)."""
    seq = tmp_path / "sequences" / "08"
    shutil.copytree(SEMANTIC_KITTI / "sequences" / "08", seq)
    return seq


def _official() -> tuple[dict, dict[str, np.ndarray]]:
    expected = json.loads((SEMANTIC_KITTI / "expected.json").read_text())
    with np.load(SEMANTIC_KITTI / "expected.npz") as data:
        return expected, dict(data)


def test_a_semantickitti_sequence_reads_as_the_official_api_reads_it(
    semantic_kitti: Path, tmp_path: Path
) -> None:
    """`convert-log kitti` with the shipped config, against semantic-kitti-api's reading.

    Points and remissions are the official reader's, bit for bit; every point lands where the
    official poses (``Tr^-1 · pose · Tr``, from 7-digit rotations) put it, to 1e-5 m (the
    log stores the rotations as unit quaternions); semantic and instance ids are the
    official ones on every point, all 34 raw ids included; the learning map gives the
    official learning ids; the camera projects as the devkit's ``P2 · Tr · X``.
    """
    from fewshot_seg.core.geometry import project_points
    from fewshot_seg.core.ontology import load_remap
    from fewshot_seg.formats.logs.point_labels import read_point_labels

    expected, official = _official()
    before = tree_digest(semantic_kitti)
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, dst)  # the shipped config
    assert result.code == 0, result.stderr
    assert tree_digest(semantic_kitti) == before  # the input is only read
    log = LogFolder(dst)
    assert log.calibration.lidar_labels.to_dict() == {
        "ontology": "semantic_kitti", "remap": "semantic_kitti",
    }  # fmt: skip
    scans = list(log.iter_scans())
    assert [s.stamp for s in scans] == expected["stamps_ns"]
    camera = log.calibration.cameras["image_2"]
    assert [camera.width, camera.height] == expected["image_size"]
    (T_vehicle_lidar,) = log.calibration.lidars.values()
    (labels,) = log.lidar_labels.values()
    learning = load_remap("semantic_kitti_learning")
    offroad6 = load_remap("semantic_kitti")
    seen: set[int] = set()
    for k, scan in enumerate(scans):
        points = read_scan(scan.path)
        np.testing.assert_array_equal(points, official[f"f{k}_points"])
        T = log.poses.at(scan.stamp) @ T_vehicle_lidar
        world = points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(world, official[f"f{k}_world"], rtol=0, atol=1e-5)
        path = labels.files[scan.stamp]
        semantic = read_point_labels(path, len(points))
        np.testing.assert_array_equal(semantic, official[f"f{k}_sem"])
        np.testing.assert_array_equal(np.fromfile(path, "<u4") >> 16, official[f"f{k}_inst"])
        seen |= set(semantic.tolist())
        # Learning ids: the target's ids, learning id 0 where the remap ignores.
        index = learning.apply(semantic)
        ids = np.where(index == X, 0, learning.target.ids[np.minimum(index, 18)])
        np.testing.assert_array_equal(ids, official[f"f{k}_learning"])
        np.testing.assert_array_equal(
            offroad6.apply(semantic), [SEMANTIC_KITTI_TABLE[v] for v in semantic]
        )
        # The devkit's projection: P2 · Tr · X, for the points in front of camera 2.
        uvw = official[f"f{k}_uvw"]
        cam = points[:, :3] @ np.linalg.inv(camera.T_vehicle_camera)[:3, :3].T
        cam += np.linalg.inv(camera.T_vehicle_camera)[:3, 3]
        index, uv = project_points(cam, camera)
        front = np.flatnonzero(uvw[:, 2] > 1.0)
        assert len(np.intersect1d(index, front)) > 50
        keep = np.isin(index, front)
        np.testing.assert_allclose(
            uv[keep], uvw[index[keep], :2] / uvw[index[keep], 2:], rtol=0, atol=1e-4
        )
    assert seen == set(SEMANTIC_KITTI_TABLE)  # every raw id of the dataset, 255 too


def test_moving_classes_go_where_the_official_learning_map_puts_them() -> None:
    """Raw ids the benchmark's learning map merges get one offroad6 class.

    The official learning ids (from the fixture) of every raw id: two raw ids with one
    learning class (moving-car and car, lane-marking and road) have one class in the
    shipped remap to offroad6, and raw 255 is the learning class of 32 (motorcyclist).
    """
    _, official = _official()
    raw = np.concatenate([official[f"f{k}_sem"] for k in range(3)])
    learned = np.concatenate([official[f"f{k}_learning"] for k in range(3)])
    pairs = set(zip(raw.tolist(), learned.tolist(), strict=True))
    learning_of = dict(pairs)
    assert len(learning_of) == len(pairs) == 34  # one learning id per raw id
    assert learning_of[255] == learning_of[32] == 8 and learning_of[0] == 0
    for learned_id in set(learning_of.values()) - {0}:
        members = [r for r, lid in learning_of.items() if lid == learned_id]
        assert len({SEMANTIC_KITTI_TABLE[r] for r in members}) == 1, members


@pytest.mark.parametrize("with_labels", [True, False])
def test_a_truncated_scan_is_refused_naming_it_with_its_size(
    semantic_kitti: Path, tmp_path: Path, with_labels: bool
) -> None:
    """A .bin cut by 14 bytes (size % 16 == 2) is refused, naming the scan and its size.

    The official reader drops the partial point silently (the fixture records it); the
    converter names the scan with its real size, with or without labels (which would be
    blamed otherwise).
    """
    expected, _ = _official()
    assert expected["cut_14_bytes"]["points_read"] == expected["points"][1] - 1
    scan = semantic_kitti / "velodyne" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-14])
    size = scan.stat().st_size
    assert size % 16 == 2
    if not with_labels:
        shutil.rmtree(semantic_kitti / "labels")
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, dst)
    assert_one_line_error(result, str(scan), f"truncated scan: {size} bytes", "multiple of 16")
    assert not dst.exists()


@pytest.mark.parametrize(
    ("cut", "fragment"),
    [
        (3, "not a .label file: {size} bytes is not a multiple of 4"),
        (4, "216 labels, but its scan 000001.bin has 217 points (the file is {size} bytes"),
    ],
)
def test_a_mis_sized_label_file_is_refused_naming_it_with_its_size(
    semantic_kitti: Path, tmp_path: Path, cut: int, fragment: str
) -> None:
    label = semantic_kitti / "labels" / "000001.label"
    label.write_bytes(label.read_bytes()[:-cut])
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, dst)
    assert_one_line_error(result, str(label), fragment.format(size=label.stat().st_size))
    assert not dst.exists()


def test_a_label_id_of_no_semantickitti_class_is_refused(
    semantic_kitti: Path, tmp_path: Path
) -> None:
    label = semantic_kitti / "labels" / "000002.label"
    ids = np.fromfile(label, "<u4")
    ids[7] = (3 << 16) | 260  # one past the last raw id (moving-other-vehicle, 259)
    ids.tofile(label)
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, dst)
    assert_one_line_error(result, str(label), "in no row of remap semantic_kitti: 260")
    assert not dst.exists()


@pytest.mark.parametrize("broken", ["truncated", "size", "format"])
def test_images_are_checked_against_their_format(
    semantic_kitti: Path, tmp_path: Path, broken: str
) -> None:
    from fewshot_seg.formats.images import write_rgb

    image = semantic_kitti / "image_2" / "000002.png"
    if broken == "truncated":
        image.write_bytes(image.read_bytes()[:-20])
        fragment = f"truncated PNG: {image.stat().st_size} bytes, without the IEND chunk"
    elif broken == "size":
        write_rgb(image, np.zeros((376, 1240, 3), np.uint8))
        fragment = "image is 1240x376, but its camera's images are 1241x376"
    else:
        image.write_bytes(b"GIF89a" + bytes(40))
        fragment = "not a readable image (46 bytes)"
    dst = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, dst)
    assert_one_line_error(result, str(image), fragment)
    assert not dst.exists()


def test_an_ontology_and_remap_given_by_path_travel_with_the_log(
    semantic_kitti: Path, tmp_path: Path
) -> None:
    """Configs given by path are copied into the log, which reads after they are gone.

    The converter config names its map ontology, label ontology and remap by paths beside
    it; the log, moved elsewhere with those files deleted, still opens, maps and scores.
    """
    from fewshot_seg.core.configs import config_root
    from fewshot_seg.core.ontology import load_ontology
    from fewshot_seg.formats.logs.point_labels import label_remap

    mine = tmp_path / "mine"
    mine.mkdir()
    root = config_root()
    shutil.copy(root / "ontologies" / "offroad6.yaml", mine / "offroad6_copy.yaml")
    shutil.copy(root / "ontologies" / "semantic_kitti.yaml", mine / "kitti_ids.yaml")
    remap = yaml.safe_load((root / "remaps" / "semantic_kitti.yaml").read_text())
    remap.update(source="kitti_ids.yaml", target="offroad6_copy.yaml")
    (mine / "kitti_remap.yaml").write_text(yaml.safe_dump(remap))
    config = mine / "convert.yaml"
    config.write_text(
        "ontology: offroad6_copy.yaml\n"
        "lidar_labels: {ontology: kitti_ids.yaml, remap: kitti_remap.yaml}\n"
    )
    made = tmp_path / "log"
    result = run_cli("convert-log", "kitti", semantic_kitti, made, "--config", config)
    assert result.code == 0, result.stderr
    shutil.rmtree(mine)
    dst = tmp_path / "elsewhere" / "log"
    shutil.move(made, dst)
    meta = yaml.safe_load((dst / "log.yaml").read_text())
    assert meta["ontology"] == "configs/ontologies/offroad6_copy.yaml"
    assert meta["lidar_labels"] == {
        "ontology": "configs/ontologies/kitti_ids.yaml",
        "remap": "configs/remaps/kitti_remap.yaml",
    }
    copied = yaml.safe_load((dst / "configs" / "remaps" / "kitti_remap.yaml").read_text())
    assert (copied["source"], copied["target"]) == (
        "../ontologies/kitti_ids.yaml", "../ontologies/offroad6_copy.yaml",
    )  # fmt: skip
    log = LogFolder(dst)
    target = load_ontology(log.calibration.ontology)
    assert target.name == "offroad6"
    remap_read = label_remap(log.calibration.lidar_labels, target, where=dst / "log.yaml")
    assert remap_read.lut[255] == OB and remap_read.lut[0] == X
    result = run_cli("map", dst, "--out", tmp_path / "map", "--voxel-size", "0.5")
    assert result.code == 0, result.stderr
