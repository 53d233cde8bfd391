"""The real RELLIS-3D frame 000104.

LiDAR projected with the release's calibration lands on the image labels the way a correct
calibration does, and clearly better than wrong ones; the frame with generated point labels goes
through convert-log, map and map-eval.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import run_cli
from scipy.spatial.transform import Rotation

from fewshot_seg.core.geometry import (
    apply_transform,
    invert_transform,
    make_transform,
    pixel_indices,
    project_points,
)

SKY, PERSON = 7, 17  # RELLIS-3D raw ids
FIGURE = Path(os.environ.get("FEWSHOT_FIGURES", "/tmp/mapping_figures")) / "rellis_projection.png"


@pytest.fixture(scope="module")
def rellis_log(tmp_path_factory) -> Path:
    """The release's synchronised frame, converted as it is (no sequence, no poses.txt)."""
    from conftest import shared_path

    frame = shared_path("datasets", "rellis3d", "sync_frame_000104")
    root = tmp_path_factory.mktemp("rellis")
    result = run_cli("convert-log", "rellis", frame, root / "log", "--labels-as-semantics")
    assert result.code == 0, result.stderr
    return root / "log"


def projection_stats(log: Path, T_camera_lidar: np.ndarray) -> dict:
    """Where the scan's points land on the label image, for one LiDAR-to-camera transform."""
    from fewshot_seg.formats.images import read_label
    from fewshot_seg.formats.logs import LogFolder, read_scan

    folder = LogFolder(log)
    camera = folder.calibration.cameras["pylon_camera_node"]
    scan = next(folder.iter_scans())
    points = read_scan(scan.path)[:, :3]
    points = points[np.abs(points).sum(axis=1) > 0]
    index, uv = project_points(apply_transform(T_camera_lidar, points), camera)
    rows, cols = pixel_indices(uv, width=camera.width, height=camera.height, scale_x=1, scale_y=1)
    label = read_label(rellis_label_path())[rows, cols]
    rng = np.linalg.norm(points[index], axis=1)
    person = rng[label == PERSON]
    return {
        "points": len(index),
        "sky": float((label == SKY).mean()),
        # The person stands ~10.6 m away in front of a far background: with a correct
        # calibration the points on its pixels are at one range.
        "person_at_one_range": float((np.abs(person - np.median(person)) < 1.0).mean())
        if len(person)
        else 0.0,
        "uv": uv,
        "range": rng,
    }


def rellis_label_path() -> Path:
    from conftest import shared_path

    return shared_path(
        "datasets", "rellis3d", "sync_frame_000104", "frame000104-1581624663_149.png"
    )


def turned(T: np.ndarray, axis: str, degrees: float) -> np.ndarray:
    return (
        make_transform(Rotation.from_euler(axis, degrees, degrees=True).as_matrix(), [0, 0, 0]) @ T
    )


def test_projection_agrees_like_a_correct_calibration(rellis_log: Path) -> None:
    from fewshot_seg.formats.logs import read_calibration

    T_vehicle_camera = (
        read_calibration(rellis_log / "log.yaml").cameras["pylon_camera_node"].T_vehicle_camera
    )
    correct = invert_transform(T_vehicle_camera)  # what the RELLIS tools do
    good = projection_stats(rellis_log, correct)
    assert good["points"] > 5000
    # LiDAR has no returns from the sky: almost nothing may land on sky pixels ...
    assert good["sky"] < 0.01
    assert good["person_at_one_range"] > 0.7
    wrong = {
        "not inverted": T_vehicle_camera,
        "2 deg yaw": turned(correct, "y", 2.0),
        "2 deg pitch": turned(correct, "x", 2.0),
    }
    for name, T in wrong.items():
        bad = projection_stats(rellis_log, T)
        # ... while a wrong calibration puts several times more there, or smears the
        # person over the background.
        assert bad["sky"] > 3 * good["sky"] or (
            bad["person_at_one_range"] < good["person_at_one_range"] - 0.15
        ), name
    write_figure(rellis_log, good, projection_stats(rellis_log, wrong["2 deg yaw"]))


def write_figure(log: Path, good: dict, bad: dict) -> None:
    """Points coloured by range over the image.

    The real calibration above, 2 degrees of yaw error below.
    """
    import cv2

    from fewshot_seg.formats.images import read_rgb, write_rgb
    from fewshot_seg.formats.top_view import draw_points, range_colours

    image = read_rgb(next((log / "camera" / "pylon_camera_node").iterdir()))
    panels = []
    for stats, title in ((good, "release calibration (inverted)"), (bad, "2 deg yaw error")):
        panel = draw_points(image, stats["uv"], range_colours(stats["range"], 2, 40), radius=2)
        panel = cv2.resize(panel, (960, 600), interpolation=cv2.INTER_AREA)
        cv2.putText(panel, title, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        panels.append(panel)
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    write_rgb(FIGURE, np.vstack(panels))


def test_rellis_map_with_label_semantics(rellis_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "map"
    result = run_cli("map", rellis_log, "--out", out, "--voxel-size", "0.2")
    assert result.code == 0, result.stderr
    df = pd.read_parquet(out / "voxels.parquet")
    meta = yaml.safe_load((out / "map.yaml").read_text())
    assert meta["frames"]["camera_frames"] == 1
    seen = df[df["class"] >= 0]
    assert len(seen) > 1000
    assert (seen["class"] == 5).mean() < 0.01  # offroad6 sky
    # The person (offroad6 obstacle, with the fence and objects) stands 10.6 m away.
    obstacle = seen[seen["class"] == 3]
    assert obstacle["range"].between(9.6, 11.6).sum() > 20


def generated_point_labels(frame: Path, log: Path) -> np.ndarray:
    """(N,) uint32 SemanticKITTI-encoded labels for the frame's scan.

    The RELLIS id of the image label under each point (with the release calibration), void
    elsewhere. The real label file of this frame is not shared; this one stands in for it.
    """
    from fewshot_seg.formats.images import read_label
    from fewshot_seg.formats.logs import read_calibration, read_scan

    camera = read_calibration(log / "log.yaml").cameras["pylon_camera_node"]
    scan = read_scan(frame / "000104.bin")
    valid = np.abs(scan[:, :3]).sum(axis=1) > 0
    index, uv = project_points(
        apply_transform(invert_transform(camera.T_vehicle_camera), scan[valid, :3]), camera
    )
    rows, cols = pixel_indices(uv, width=camera.width, height=camera.height, scale_x=1, scale_y=1)
    labels = np.zeros(len(scan), dtype=np.uint32)
    labels[np.flatnonzero(valid)[index]] = read_label(rellis_label_path())[rows, cols]
    return labels | (np.uint32(1) << 16)  # an instance id in the high bits, to be ignored


def test_rellis_frame_with_point_labels_end_to_end(rellis_log: Path, tmp_path: Path) -> None:
    from conftest import shared_path

    frame = shared_path("datasets", "rellis3d", "sync_frame_000104")
    flat = tmp_path / "sync_frame_000104"
    flat.mkdir()
    for path in frame.iterdir():  # links, never copies, of the shared files
        (flat / path.name).symlink_to(path)
    generated_point_labels(frame, rellis_log).tofile(flat / "000104.label")
    log = tmp_path / "log"
    result = run_cli("convert-log", "rellis", flat, log, "--labels-as-semantics")
    assert result.code == 0, result.stderr
    result = run_cli("map", log, "--out", tmp_path / "map", "--voxel-size", "0.2")
    assert result.code == 0, result.stderr
    out = tmp_path / "eval"
    result = run_cli("map-eval", tmp_path / "map", log, "--out", out, "--compare", "bayes")
    assert result.code == 0, result.stderr
    import json

    metrics = json.loads((out / "map_metrics.json").read_text())
    assert metrics["truth"] == "lidar-labels" and set(metrics["methods"]) == {"range", "bayes"}
    # Labels and semantics come from the same image: points disagree only where a voxel
    # holds points of several classes (edges, the person against the background).
    assert metrics["points_compared"] > 5000
    assert 0.9 < metrics["point_agreement"] < 1.0
    assert metrics["by_boundary_distance"]["1"]["point_agreement"] < metrics["point_agreement"]
    assert metrics["iou"]["vegetation"] > 80 and metrics["coverage"] > 0.1
