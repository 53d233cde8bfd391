"""The log folder's schemas and its one writer (LogWriter).

Schemas: log.yaml, the topics YAML, the KITTI and RELLIS converter configs, RELLIS
transforms.yaml.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs import LogFolder, LogWriter, LogYaml, read_calibration
from fewshot_seg.formats.logs.kitti import KittiConfig
from fewshot_seg.formats.logs.rellis import RellisConfig, read_rellis_transform
from fewshot_seg.formats.logs.topics import read_topics
from tests.support.world import write_synthetic_log

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "mapping"


def _structure(node: object) -> object:
    """The shape of a YAML tree: mapping keys (sensor names as ``<name>``) and list lengths."""
    if isinstance(node, dict):
        return {key: _structure(value) for key, value in node.items()}
    if isinstance(node, list):
        return [_structure(value) for value in node]
    return type(node).__name__


def _sensors_anonymous(data: dict) -> dict:
    out = dict(data)
    for section in ("cameras", "lidars"):
        out[section] = {"<name>": next(iter(data[section].values()))}
    return out


@pytest.fixture(scope="module")
def writer_log(tmp_path_factory) -> Path:
    """A log written by LogWriter directly (the test world)."""
    return write_synthetic_log(tmp_path_factory.mktemp("writer") / "log", scans=2)


def test_synth_log_yaml_has_the_structure_of_a_writer_log(popup_log: Path, writer_log: Path):
    synth = yaml.safe_load((popup_log / "log.yaml").read_text())
    written = yaml.safe_load((writer_log / "log.yaml").read_text())
    assert list(synth) == list(written) == ["ontology", "cameras", "lidars"]
    assert _structure(_sensors_anonymous(synth)) == _structure(_sensors_anonymous(written))
    camera = next(iter(synth["cameras"].values()))
    assert list(camera) == ["width", "height", "K", "dist", "T_vehicle_camera"]
    assert len(camera["K"]) == 4 and len(camera["dist"]) == 5
    assert np.array(camera["T_vehicle_camera"]).shape == (4, 4)


@pytest.mark.parametrize("which", ["popup", "writer"])
def test_log_yaml_reads_back_to_the_same_file(popup_log: Path, writer_log: Path, which: str):
    root = popup_log if which == "popup" else writer_log
    text = (root / "log.yaml").read_text()
    calibration = read_calibration(root / "log.yaml")
    assert yaml.safe_dump(calibration.to_dict(), sort_keys=False) == text
    LogYaml.model_validate(yaml.safe_load(text))  # every written key is a schema key


def test_synth_labels_log_declares_camera_labels(tmp_path: Path) -> None:
    from fewshot_seg.synth.log import LogOptions, write_synth_log

    options = LogOptions(size=(32, 24), rate_hz=1.0, azimuth_steps=16, labels=True)
    write_synth_log(tmp_path / "log", scenario="drive", biome="forest", seed=1, options=options)
    data = yaml.safe_load((tmp_path / "log" / "log.yaml").read_text())
    assert data["camera_labels"] == {"ontology": "ours10", "remap": "ours10"}
    log = LogFolder(tmp_path / "log")
    assert log.camera_labels_ontology == "ours10"
    assert set(log.camera_labels["front"].stamps) == set(log.cameras["front"].stamps)
    # Sidecar files of the simulator sit beside the format's entries, and readers skip them.
    assert (tmp_path / "log" / "scenario.yaml").is_file()
    assert len(list((tmp_path / "log" / "gt" / "front").iterdir())) == len(log.cameras["front"])


@pytest.mark.parametrize(
    ("edit", "fragments"),
    [
        (lambda d: d.update(colour="red"), ("unknown config keys: colour",)),
        (
            lambda d: d["cameras"]["front"].update(fov=90),
            ("unknown config keys: cameras.front.fov",),
        ),
        (lambda d: d["cameras"]["front"].update(K=[0, 1, 2, 3]), ("cameras.front.K", "fx, fy > 0")),
        (lambda d: d["cameras"]["front"].update(dist=[0, 0]), ("cameras.front.dist",)),
        (lambda d: d["cameras"]["front"].update(width=-3), ("cameras.front.width",)),
        (lambda d: d.update(lidars={}), ("lidars", "no lidars")),
        (lambda d: d.pop("ontology"), ("ontology: required key is missing",)),
        (lambda d: d.update(camera_labels={"remap": "ours10"}), ("camera_labels.ontology",)),
        (
            lambda d: d["lidars"]["top"].update(T_vehicle_lidar=[[1, 0], [0, 1]]),
            ("lidars.top.T_vehicle_lidar", "4x4"),
        ),
    ],
)
def test_bad_log_yaml_names_file_and_key_path(
    writer_log: Path, tmp_path: Path, edit, fragments: tuple[str, ...]
) -> None:
    log = tmp_path / "log"
    shutil.copytree(writer_log, log)
    data = yaml.safe_load((log / "log.yaml").read_text())
    edit(data)
    (log / "log.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(FewshotError) as err:
        LogFolder(log)
    assert err.value.path == str(log / "log.yaml")
    for fragment in fragments:
        assert fragment in err.value.message
    out = tmp_path / "map"
    assert_one_line_error(run_cli("map", log, "--out", out), "log.yaml", fragments[0])
    assert not out.exists()


TOPICS = {
    "pose": {"odometry": "/odom"},
    "lidars": {"top": {"topic": "/top/points"}},
    "cameras": {"front": {"image": "/front/image", "info": "/front/camera_info"}},
}


def test_topics_defaults_and_table(tmp_path: Path) -> None:
    path = tmp_path / "topics.yaml"
    path.write_text(yaml.safe_dump(TOPICS))
    cfg = read_topics(path)
    assert (cfg.ontology, cfg.vehicle_frame, cfg.tf_static) == (
        "offroad6",
        "base_link",
        "/tf_static",
    )
    assert cfg.topics == {
        "/top/points": ("lidar", "top"),
        "/front/image": ("image", "front"),
        "/front/camera_info": ("info", "front"),
        "/odom": ("odometry", ""),
        "/tf_static": ("tf_static", ""),
    }
    assert cfg.lidars["top"].T_vehicle_lidar is None
    example = read_topics(CONFIGS / "topics_example.yaml")
    assert example.lidars["top"].topic == "/lidar/top/points"


def test_topics_sections_left_empty_read_as_left_out(tmp_path: Path) -> None:
    """``cameras:`` / ``events:`` with nothing under them (YAML null) mean none."""
    path = tmp_path / "topics.yaml"
    path.write_text(yaml.safe_dump({**TOPICS, "cameras": None, "events": None}))
    empty = read_topics(path)
    path.write_text(yaml.safe_dump({k: v for k, v in TOPICS.items() if k != "cameras"}))
    left_out = read_topics(path)
    assert empty.cameras == left_out.cameras == {}
    assert empty.events == {} and empty.topics == left_out.topics


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"lidar": {"top": {"topic": "/x"}}}, "unknown config keys: lidar"),
        ({"lidars": {"top": {"topic": "/x", "rate": 10}}}, "unknown config keys: lidars.top.rate"),
        ({"lidars": {}}, "'lidars' must map names"),
        ({"pose": {"tf": "/tf"}}, "needs 'parent'"),
        ({"pose": {"odometry": "/odom", "tf": "/tf", "parent": "odom"}}, "'pose' needs"),
        ({"pose": {"odometry": "/odom", "parent": "odom"}}, "'parent' goes with 'tf'"),
        ({"cameras": {"front": {"image": "/i"}}}, "cameras.front.info: required key"),
        (
            {"lidars": {"top": {"topic": "/top/points"}, "side": {"topic": "/top/points"}}},
            "lidars.side.topic: topic /top/points is already the lidar top",
        ),
        (
            {"lidars": {"top": {"topic": "/t", "T_vehicle_lidar": (2 * np.eye(4)).tolist()}}},
            "lidars.top.T_vehicle_lidar: not a rigid transform",
        ),
    ],
)
def test_bad_topics_name_file_and_key_path(tmp_path: Path, change: dict, fragment: str) -> None:
    path = tmp_path / "topics.yaml"
    path.write_text(yaml.safe_dump({**TOPICS, **change}, sort_keys=False))
    with pytest.raises(FewshotError) as err:
        read_topics(path)
    assert err.value.path == str(path)
    assert fragment in err.value.message


def test_shipped_converter_configs_validate() -> None:
    kitti = KittiConfig.model_validate(yaml.safe_load((CONFIGS / "kitti.yaml").read_text()))
    assert (kitti.camera.folder, kitti.camera.projection_key, kitti.lidar) == (
        "image_2",
        "P2",
        "velodyne",
    )
    # The shipped configs name the shipped LiDAR ontologies and their remaps to offroad6.
    assert kitti.lidar_labels is not None
    assert kitti.lidar_labels.to_dict() == {"ontology": "semantic_kitti", "remap": "semantic_kitti"}
    rellis = RellisConfig.model_validate(yaml.safe_load((CONFIGS / "rellis.yaml").read_text()))
    assert rellis.transform_key == "os1_cloud_node-pylon_camera_node"
    assert rellis.lidar_labels is not None
    assert rellis.lidar_labels.to_dict() == {"ontology": "rellis_lidar", "remap": "rellis_lidar"}
    assert len(rellis.dist) == 5


def test_bad_converter_configs_name_the_key(tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    (seq / "velodyne").mkdir(parents=True)
    config = tmp_path / "kitti.yaml"
    config.write_text("camera: {folder: image_2, fov: 90}\n")
    result = run_cli("convert-log", "kitti", seq, tmp_path / "log", "--config", config)
    assert_one_line_error(result, str(config), "unknown config keys: camera.fov")
    config.write_text("start_ns: -5\n")
    result = run_cli("convert-log", "kitti", seq, tmp_path / "log", "--config", config)
    assert_one_line_error(result, str(config), "start_ns")
    rellis = tmp_path / "rellis.yaml"
    rellis.write_text("camera: pylon_camera_node\ndist: [0, 0, 0, 0, 0]\n")
    from fewshot_seg.formats.logs.rellis import convert_rellis

    with pytest.raises(FewshotError, match="transform_key: required key is missing") as err:
        convert_rellis(seq, tmp_path / "log", config=rellis)
    assert err.value.path == str(rellis)
    assert not (tmp_path / "log").exists()


def test_rellis_transform_entry_is_checked_alone(tmp_path: Path) -> None:
    path = tmp_path / "transforms.yaml"
    entry = {"q": {"w": 1, "x": 0, "y": 0, "z": 0}, "t": {"x": 1, "y": 2, "z": 3}}
    path.write_text(yaml.safe_dump({"a-b": entry, "other": {"anything": [1, 2]}}))
    T = read_rellis_transform(path, "a-b")
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    with pytest.raises(FewshotError, match="no 'c-d'"):
        read_rellis_transform(path, "c-d")
    path.write_text(yaml.safe_dump({"a-b": {**entry, "t": {"x": 1, "y": 2}}}))
    with pytest.raises(FewshotError, match="a-b.t.z: required key is missing"):
        read_rellis_transform(path, "a-b")


def test_writer_poses_sidecars_and_refusals(tmp_path: Path) -> None:
    from fewshot_seg.formats.logs import LogCalibration

    calibration = LogCalibration("offroad6", {}, {"top": np.eye(4)})
    stamps = np.array([30, 10, 20], dtype=np.int64)
    xyz = np.array([[3.0, 0, 0], [1.0 / 3.0, 0, 0], [2.0, 0, 0]])
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    with LogWriter(tmp_path / "log", pose_digits=5) as log:
        log.calibration = calibration
        log.add_poses(stamps, xyz, quats)
        log.add_pose(20, [9.0, 0, 0], [0, 0, 0, 1])  # the last pose of a stamp wins
        log.write_scan("top", 10, np.zeros((3, 4), np.float32))
        (log.sidecar("notes/readme.txt")).write_text("not part of the format")
        for bad in ("lidar/top/1.bin", "log.yaml", "../escape.txt", "/abs.txt"):
            with pytest.raises(ValueError):
                log.sidecar(bad)
    table = pd.read_csv(tmp_path / "log" / "poses.csv", dtype=str)
    assert table["stamp_ns"].tolist() == ["10", "20", "30"]
    assert table["x"].tolist() == ["0.33333", "9", "3"]
    assert (tmp_path / "log" / "notes" / "readme.txt").is_file()
    assert LogFolder(tmp_path / "log").num_scans() == 1
    with pytest.raises(FewshotError, match="no calibration"), LogWriter(tmp_path / "empty"):
        pass
    assert not (tmp_path / "empty").exists()
    # A calibration no reader would accept is refused when written, naming the key path.
    skewed = np.eye(4)
    skewed[0, 1] = 0.5
    with pytest.raises(FewshotError, match="lidars.top.T_vehicle_lidar: not a rigid") as err:
        with LogWriter(tmp_path / "skewed") as log:
            log.calibration = LogCalibration("offroad6", {}, {"top": skewed})
            log.add_pose(0, [0, 0, 0], [0, 0, 0, 1])
    assert err.value.path == str(tmp_path / "skewed" / "log.yaml")
    assert not (tmp_path / "skewed").exists()


def test_configs_given_by_path_are_copied_into_the_log(tmp_path: Path) -> None:
    """LogWriter.config_reference: a name stays a name; a file is copied and read beside.

    A remap's ontologies given by path travel with it; two different files of one name are
    refused; ``configs/`` is the format's, not a sidecar's; log.yaml's relative paths are
    looked up beside it (the log opened from another working folder).
    """
    from fewshot_seg.core.ontology import load_ontology, load_remap
    from fewshot_seg.formats.logs import LogCalibration
    from fewshot_seg.formats.logs.point_labels import PointLabelSpec

    src = tmp_path / "src"
    (src / "sub").mkdir(parents=True)
    (src / "mine.yaml").write_text("name: mine\nclasses: [{id: 255, name: a}, {id: 7, name: b}]\n")
    (src / "sub" / "mine.yaml").write_text("name: mine\nclasses: [{id: 1, name: c}]\n")
    (src / "mine_remap.yaml").write_text(
        "source: mine.yaml\ntarget: offroad6\nmapping: {obstacle: [a], ignore: [b]}\n"
    )
    dst = tmp_path / "log"
    with LogWriter(dst) as log:
        assert log.config_reference("ontologies", "offroad6") == "offroad6"
        spec = log.label_spec_reference(
            PointLabelSpec(ontology="mine.yaml", remap="mine_remap.yaml"), src / "convert.yaml"
        )
        assert spec.to_dict() == {
            "ontology": "configs/ontologies/mine.yaml",
            "remap": "configs/remaps/mine_remap.yaml",
        }
        with pytest.raises(FewshotError, match="another file named mine.yaml"):
            log.config_reference("ontologies", src / "sub" / "mine.yaml")
        with pytest.raises(ValueError):
            log.sidecar("configs/notes.txt")
        log.calibration = LogCalibration("offroad6", {}, {"top": np.eye(4)}, spec)
        log.add_pose(0, [0, 0, 0], [0, 0, 0, 1])
    copied = yaml.safe_load((dst / "configs" / "remaps" / "mine_remap.yaml").read_text())
    assert copied["source"] == "../ontologies/mine.yaml" and copied["target"] == "offroad6"
    shutil.rmtree(src)
    labels = read_calibration(dst / "log.yaml").lidar_labels
    assert labels is not None and labels.remap is not None
    assert Path(labels.ontology) == dst / "configs" / "ontologies" / "mine.yaml"
    assert load_ontology(labels.ontology).ids.tolist() == [255, 7]
    remap = load_remap(labels.remap)
    assert remap.lut[255] == 3 and remap.lut[7] == 255  # 255 is a class of mine
