"""`fewshot convert-log bag`.

ROS 1 and ROS 2 bags written here with the rosbags writer from a generated log folder convert
back to that log and map to the same voxels.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

pytest.importorskip("rosbags")


from fewshot_seg.formats.images import read_rgb  # noqa: E402
from fewshot_seg.formats.logs import LogFolder, read_scan  # noqa: E402
from tests.support.bags import write_bag  # noqa: E402
from tests.support.world import write_synthetic_log  # noqa: E402

TOPICS = {
    "ontology": "offroad6",
    "vehicle_frame": "base_link",
    "pose": {"odometry": "/odom"},
    "lidars": {"top": {"topic": "/top/points"}, "side": {"topic": "/side/points"}},
    "cameras": {
        "front": {"image": "/front/image", "info": "/front/camera_info"},
        "left": {"image": "/left/image", "info": "/left/camera_info"},
    },
}


@pytest.fixture(scope="module")
def source_log(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bag_src")
    return write_synthetic_log(
        root / "log", scans=3, lidars=("top", "side"), cameras=("front", "left")
    )


@pytest.fixture(scope="module")
def source_map(source_log: Path, tmp_path_factory) -> pd.DataFrame:
    out = tmp_path_factory.mktemp("bag_map") / "map"
    assert run_cli("map", source_log, "--out", out).code == 0
    return pd.read_parquet(out / "voxels.parquet")


@pytest.mark.slow
@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_bag_converts_and_maps_like_its_folder(
    source_log: Path, source_map: pd.DataFrame, tmp_path: Path, ros1: bool
) -> None:
    bag = write_bag(source_log, tmp_path / ("drive.bag" if ros1 else "drive"), ros1)
    topics = tmp_path / "topics.yaml"
    topics.write_text(yaml.safe_dump(TOPICS, sort_keys=False))
    dst = tmp_path / "converted"
    result = run_cli("convert-log", "bag", bag, dst, "--topics", topics)
    assert result.code == 0, result.stderr
    assert "6 scans" in result.stdout

    a, b = LogFolder(source_log), LogFolder(dst)
    for name, cam in a.calibration.cameras.items():
        other = b.calibration.cameras[name]
        np.testing.assert_allclose(other.K, cam.K)
        np.testing.assert_allclose(other.dist, cam.dist)
        np.testing.assert_allclose(other.T_vehicle_camera, cam.T_vehicle_camera, atol=1e-12)
        stamp = int(a.cameras[name].stamps[0])
        np.testing.assert_array_equal(
            read_rgb(b.image_path(name, stamp)), read_rgb(a.image_path(name, stamp))
        )
    for name, T in a.calibration.lidars.items():
        np.testing.assert_allclose(b.calibration.lidars[name], T, atol=1e-12)
    for sa, sb in zip(a.iter_scans(), b.iter_scans(), strict=True):
        assert (sa.lidar, sa.stamp) == (sb.lidar, sb.stamp)
        np.testing.assert_array_equal(read_scan(sa.path), read_scan(sb.path))
    np.testing.assert_array_equal(a.poses.stamps, b.poses.stamps)
    np.testing.assert_allclose(a.poses.translations, b.poses.translations)

    # Bags carry no semantics: give the converted log the source's, then map both.
    shutil.copytree(source_log / "semantics", dst / "semantics")
    out = tmp_path / "map"
    assert run_cli("map", dst, "--out", out).code == 0
    got = pd.read_parquet(out / "voxels.parquet")
    exact = ["ix", "iy", "iz", "x", "y", "z", "hits", "class"]
    pd.testing.assert_frame_equal(got[exact], source_map[exact])
    np.testing.assert_allclose(got["range"], source_map["range"], rtol=1e-6)
    np.testing.assert_allclose(got["confidence"], source_map["confidence"], atol=1e-6)


def test_bag_bad_inputs(source_log: Path, tmp_path: Path) -> None:
    bag = write_bag(source_log, tmp_path / "drive", ros1=False)
    topics = tmp_path / "topics.yaml"
    dst = tmp_path / "converted"
    missing = dict(TOPICS, lidars={"top": {"topic": "/nope/points"}})
    topics.write_text(yaml.safe_dump(missing, sort_keys=False))
    assert_one_line_error(
        run_cli("convert-log", "bag", bag, dst, "--topics", topics), "topics.yaml", "/nope/points"
    )
    no_info = dict(TOPICS, cameras={"front": {"image": "/front/image", "info": "/odom"}})
    topics.write_text(yaml.safe_dump(no_info, sort_keys=False))
    # The info topic carries no CameraInfo: the camera has no K.
    assert_one_line_error(run_cli("convert-log", "bag", bag, dst, "--topics", topics), "/odom")
    topics.write_text("lidars: [\n")
    assert_one_line_error(
        run_cli("convert-log", "bag", bag, dst, "--topics", topics), "topics.yaml", "malformed YAML"
    )
    topics.write_text(yaml.safe_dump(TOPICS, sort_keys=False))
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    assert_one_line_error(
        run_cli("convert-log", "bag", tmp_path / "junk.bag", dst, "--topics", topics), "junk.bag"
    )
    assert not dst.exists()
