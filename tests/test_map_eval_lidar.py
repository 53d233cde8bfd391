"""`fewshot map-eval --truth lidar-labels` on generated sequences with known point labels.

The RELLIS-3D and SemanticKITTI sequences come from tests/lidar_label_logs.py.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import assert_one_line_error, run_cli
from lidar_label_logs import (
    SCANS,
    SEMANTIC_KITTI_IDS,
    VOXEL,
    kitti_label_semantics,
    write_kitti_sequence,
    write_rellis_sequence,
)
from scipy.spatial.transform import Rotation

from fewshot_seg.core.geometry import make_transform
from fewshot_seg.formats.logs import LogFolder


def _convert(layout: str, root: Path) -> Path:
    log = root / f"{layout}_log"
    if layout == "rellis":
        seq = write_rellis_sequence(root / "src")
        result = run_cli("convert-log", "rellis", seq, log, "--labels-as-semantics")
    else:
        seq, config = write_kitti_sequence(root / "src")
        result = run_cli("convert-log", "kitti", seq, log, "--config", config)
    assert result.code == 0, result.stderr
    if layout == "kitti":
        kitti_label_semantics(log, root / "src")
    return log


@pytest.fixture(scope="module", params=["rellis", "kitti"])
def labelled_log(request, tmp_path_factory) -> Path:
    return _convert(request.param, tmp_path_factory.mktemp(request.param))


def _map_and_eval(log: Path, root: Path, *extra: str) -> dict:
    result = run_cli("map", log, "--out", root / "map", "--voxel-size", str(VOXEL))
    assert result.code == 0, result.stderr
    result = run_cli("map-eval", root / "map", log, "--out", root / "eval", *extra)
    assert result.code == 0, result.stderr
    return json.loads((root / "eval" / "map_metrics.json").read_text())


def _turned(log: Path, dst: Path, degrees: float) -> Path:
    """A copy of ``log`` whose camera is turned by ``degrees`` about its vertical axis."""
    shutil.copytree(log, dst)
    meta = yaml.safe_load((dst / "log.yaml").read_text())
    (camera,) = meta["cameras"].values()
    turn = make_transform(Rotation.from_euler("y", degrees, degrees=True).as_matrix(), [0, 0, 0])
    camera["T_vehicle_camera"] = (np.asarray(camera["T_vehicle_camera"]) @ turn).tolist()
    (dst / "log.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return dst


def test_converted_logs_carry_the_point_labels(labelled_log: Path) -> None:
    log = LogFolder(labelled_log)
    # The RELLIS-3D LiDAR ontology, as configs/mapping/rellis.yaml (and the KITTI-layout
    # sequence's YAML) names it: a name, which resolves wherever the project is installed.
    assert log.calibration.lidar_labels.ontology == "rellis_lidar"
    (stream,) = log.lidar_labels.values()
    assert len(stream) == SCANS
    # Copied unchanged, instance bits included, under the scan's stamp.
    (lidar,) = log.scans
    assert stream.files.keys() == log.scans[lidar].files.keys()
    raw = np.fromfile(stream.files[int(stream.stamps[0])], "<u4")
    assert (raw >> 16).max() == 7 and set(np.unique(raw & 0xFFFF)) >= {0, 3, 6, 9}


def test_perfect_semantics_agree_with_every_point(labelled_log: Path, tmp_path: Path) -> None:
    metrics = _map_and_eval(labelled_log, tmp_path, "--truth", "lidar-labels", "--no-compare")
    assert metrics["truth"] == "lidar-labels"
    assert metrics["point_agreement"] == 1.0
    assert metrics["points_compared"] > 5000
    for band in ("0-10", "10-20", "20-40"):
        assert metrics["by_range"][band]["point_agreement"] == 1.0, band
        assert metrics["by_range"][band]["points"] > 100, band
    assert metrics["by_boundary_distance"]["1"]["point_agreement"] == 1.0
    # Voxel IoU is 100 for every class present; water points are left out, and counted.
    assert {k: v for k, v in metrics["iou"].items() if v is not None} == {
        "ground": 100.0, "grass": 100.0, "vegetation": 100.0, "obstacle": 100.0,
    }  # fmt: skip
    assert metrics["iou"]["water"] is None and metrics["miou"] == 100.0
    assert metrics["water_points_excluded"] > 100
    assert metrics["unlabelled_points"] > 100
    assert metrics["labelled_scans"] == SCANS and metrics["labelled_scans_without_pose"] == 0
    # One camera looking ahead: most of the 360-degree scans get no class.
    assert 0.1 < metrics["coverage"] < 0.5


def test_a_turned_camera_scores_less_and_worse_far(labelled_log: Path, tmp_path: Path) -> None:
    turned = _turned(labelled_log, tmp_path / "turned_log", 2.0)
    metrics = _map_and_eval(turned, tmp_path, "--truth", "lidar-labels", "--no-compare")
    assert metrics["point_agreement"] < 0.97
    near = metrics["by_range"]["0-10"]["point_agreement"]
    far = metrics["by_range"]["20-40"]["point_agreement"]
    assert far < near - 0.1, (near, far)
    # The errors bleed across class boundaries: voxels touching one fare worst.
    boundary = metrics["by_boundary_distance"]
    assert boundary["1"]["point_agreement"] < boundary["2"]["point_agreement"] - 0.05


def test_compare_scores_other_fusions_side_by_side(labelled_log: Path, tmp_path: Path) -> None:
    metrics = _map_and_eval(
        labelled_log, tmp_path, "--compare", "bayes,vote", "--compare", "average"
    )
    assert list(metrics["methods"]) == ["range", "bayes", "vote", "average"]
    for name, method in metrics["methods"].items():
        # Every point of a voxel has one class: every fusion agrees perfectly.
        assert method["point_agreement"] == 1.0, name
        assert method["points_compared"] == metrics["points_compared"]
    table = (tmp_path / "eval" / "map_metrics.md").read_text()
    assert "| vote |" in table and "20-40 m %" in table


def _first_label(log: Path) -> Path:
    return sorted((log / "lidar_labels").rglob("*.label"))[0]


def test_bad_label_files_exit_2_and_write_nothing(labelled_log: Path, tmp_path: Path) -> None:
    result = run_cli("map", labelled_log, "--out", tmp_path / "map", "--voxel-size", str(VOXEL))
    assert result.code == 0, result.stderr

    def orphan(label: Path) -> Path:
        extra = label.with_name(f"{int(label.stem) + 1}.label")
        extra.write_bytes(label.read_bytes())
        return extra

    cases = {
        "count": (lambda p: p.write_bytes(p.read_bytes()[:-8]), "labels, but its scan has"),
        "id": (
            lambda p: p.write_bytes(np.r_[np.fromfile(p, "<u4")[:-1], 2].astype("<u4").tobytes()),
            "in no row of remap rellis_lidar: 2",
        ),
        "orphan": (orphan, "no scan of lidar"),
    }
    for name, (damage, fragment) in cases.items():
        bad = tmp_path / f"log_{name}"
        shutil.copytree(labelled_log, bad)
        label = _first_label(bad)
        named = damage(label)
        named = named if isinstance(named, Path) else label  # orphan: the new file
        out = tmp_path / f"eval_{name}"
        result = run_cli("map-eval", tmp_path / "map", bad, "--out", out, "--no-compare")
        assert_one_line_error(result, str(named), fragment)
        assert not out.exists()
    unnamed = tmp_path / "log_unnamed"
    shutil.copytree(labelled_log, unnamed)
    meta = yaml.safe_load((unnamed / "log.yaml").read_text())
    del meta["lidar_labels"]
    (unnamed / "log.yaml").write_text(yaml.safe_dump(meta))
    out = tmp_path / "eval_unnamed"
    result = run_cli("map-eval", tmp_path / "map", unnamed, "--out", out)
    assert_one_line_error(result, "log.yaml", "names the ontology")
    assert not out.exists()


def test_no_labels_and_unknown_truth(labelled_log: Path, tmp_path: Path) -> None:
    result = run_cli("map", labelled_log, "--out", tmp_path / "map", "--voxel-size", str(VOXEL))
    assert result.code == 0, result.stderr
    bare = tmp_path / "bare"
    shutil.copytree(labelled_log, bare)
    shutil.rmtree(bare / "lidar_labels")
    result = run_cli(
        "map-eval", tmp_path / "map", bare, "--out", tmp_path / "o", "--truth", "lidar-labels"
    )
    assert_one_line_error(result, "lidar_labels", "no labelled scans")
    result = run_cli("map-eval", tmp_path / "map", bare, "--out", tmp_path / "o", "--truth", "gt")
    assert_one_line_error(result, "--truth", "unknown 'gt'")
    assert not (tmp_path / "o").exists()


def test_one_command_scores_a_semantickitti_log(tmp_path: Path) -> None:
    """A sequence with SemanticKITTI's own ids scores in the paper's classes, nothing written.

    `convert-log kitti` with the shipped config (SemanticKITTI's ontology and its remap to
    offroad6), `map`, then `map-eval --truth lidar-labels`: raw id 255 (moving-motorcyclist)
    is an obstacle, not unlabelled; 0 (unlabeled) is unlabelled; ids above 255 (252
    moving-car) are read from their 16 bits.
    """
    from fewshot_seg.core.ontology import load_remap

    seq, config = write_kitti_sequence(tmp_path / "src", semantic_kitti=True)
    assert config is None
    log = tmp_path / "log"
    result = run_cli("convert-log", "kitti", seq, log)
    assert result.code == 0, result.stderr
    meta = yaml.safe_load((log / "log.yaml").read_text())
    assert meta["lidar_labels"] == {"ontology": "semantic_kitti", "remap": "semantic_kitti"}
    kitti_label_semantics(log, tmp_path / "src", "semantic_kitti")
    metrics = _map_and_eval(log, tmp_path, "--truth", "lidar-labels", "--no-compare")
    assert metrics["truth"] == "lidar-labels"
    assert metrics["point_agreement"] == 1.0 and metrics["points_compared"] > 5000
    present = {k: v for k, v in metrics["iou"].items() if v is not None}
    assert present == {"ground": 100.0, "grass": 100.0, "vegetation": 100.0, "obstacle": 100.0}
    assert metrics["water_points_excluded"] == 0 and metrics["unlabelled_points"] > 100
    # Every point with a return and an id other than 0 is labelled: 255 included.
    remap = load_remap("semantic_kitti")
    assert remap.lut[255] == 3 and remap.lut[252] == 3 and remap.lut[0] == 255
    ids = np.concatenate([np.fromfile(p, "<u4") & 0xFFFF for p in _files(log, "lidar_labels")])
    points = np.concatenate([np.fromfile(p, "<f4").reshape(-1, 4) for p in _files(log, "lidar")])
    returns = np.abs(points[:, :3]).sum(axis=1) > 0
    assert set(np.unique(ids)) == set(SEMANTIC_KITTI_IDS.tolist())
    assert metrics["unlabelled_points"] == int((returns & (ids == 0)).sum())
    assert metrics["labelled_points"] == int((returns & (ids != 0)).sum())
    assert int((returns & (ids == 255)).sum()) > 100


def _files(log: Path, folder: str) -> list[Path]:
    """The files of ``log/folder/<sensor>/``, in stamp order."""
    return sorted((log / folder).rglob("*.*"), key=lambda p: int(p.stem))
