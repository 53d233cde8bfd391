"""`fewshot map-eval`: voxel IoU against ground truth, hazard response, reverse degradation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import assert_one_line_error

from fewshot_seg.core.iou import label_iou
from fewshot_seg.mapping.map_voxels import classes_at


def test_voxel_iou_by_hand():
    truth = np.array([0, 0, 0, 1, 1, 2])
    pred = np.array([0, 0, 1, 1, 2, 2])
    iou, union = label_iou(pred, truth, 4)
    # class 0: tp 2, union 3; class 1: tp 1, union 3; class 2: tp 1, union 2; class 3: empty.
    np.testing.assert_allclose(iou[:3], [200 / 3, 100 / 3, 50])
    assert np.isnan(iou[3]) and union[3] == 0


def test_classes_at_finds_voxels_by_index():
    index = np.array([[0, 0, 0], [5, -3, 2], [-1, 7, 9]])
    cls = np.array([3, 1, 4])
    query = np.array([[-1, 7, 9], [1, 1, 1], [5, -3, 2]])
    np.testing.assert_array_equal(classes_at(index, cls, query), [4, -1, 1])


@pytest.fixture(scope="module")
def popup_eval(popup_log, tmp_path_factory):
    from conftest import run_cli

    root = tmp_path_factory.mktemp("map_eval")
    result = run_cli("map", popup_log, "--out", root / "map", "--fusion", "range")
    assert result.code == 0, result.stderr
    result = run_cli("map-eval", root / "map", popup_log, "--out", root / "eval")
    assert result.code == 0, result.stderr
    return root, json.loads((root / "eval" / "map_metrics.json").read_text())


@pytest.mark.slow
def test_popup_range_fusion_beats_bayes(popup_eval):
    """The paper's claim, measured.

    Range fusion marks the popped-up rock within one scan of the close view and keeps (almost)
    every correct voxel through the reverse; the Bayesian baseline is worse on at least one of
    the two.
    """
    root, metrics = popup_eval
    range_, bayes = metrics["methods"]["range"], metrics["methods"]["bayes"]
    assert range_["hazard_response_frames"] is not None
    assert range_["hazard_response_frames"] <= 1
    assert range_["reverse_degraded_fraction"] <= 0.01
    bayes_response = bayes["hazard_response_frames"]
    slower = bayes_response is None or bayes_response > range_["hazard_response_frames"]
    assert slower or bayes["reverse_degraded_fraction"] > range_["reverse_degraded_fraction"]


@pytest.mark.slow
def test_metrics_file_and_table(popup_eval):
    root, metrics = popup_eval
    assert metrics["fusion"] == "range" and metrics["truth"] == "voxels"
    assert set(metrics["iou"]) == {"ground", "grass", "vegetation", "obstacle", "water", "sky"}
    values = [v for v in metrics["iou"].values() if v is not None]
    assert metrics["miou"] == pytest.approx(np.mean(values), abs=1e-3)
    assert 0 < metrics["coverage"] <= 1 and metrics["gt_voxels"] > 0
    # The top level is the evaluated map's own score.
    assert metrics["miou"] == metrics["methods"]["range"]["miou"]
    table = (root / "eval" / "map_metrics.md").read_text()
    assert "| range |" in table and "| bayes |" in table


@pytest.mark.slow
def test_a_perfect_map_scores_100(popup_log, tmp_path):
    """Writing the ground truth itself as the map gives IoU 100 on every class present."""
    import pandas as pd

    gt = pd.read_parquet(popup_log / "gt_voxels.parquet")
    gt = gt[gt["class"] >= 0]
    folder = tmp_path / "map"
    folder.mkdir()
    gt[["ix", "iy", "iz", "class"]].to_parquet(folder / "voxels.parquet")
    (folder / "map.yaml").write_text(yaml.safe_dump({"voxel_size": 0.2, "fusion": "range"}))
    from fewshot_seg.mapping.map_eval import evaluate_map

    (score,) = evaluate_map(folder, popup_log, compare=())
    present = set(gt["class"].unique())
    classes = ["ground", "grass", "vegetation", "obstacle", "water", "sky"]
    for index, name in enumerate(classes):
        assert score.iou[name] == (100.0 if index in present else None)
    assert score.coverage == 1.0 and score.unmatched_map_voxels == 0


@pytest.mark.slow
def test_bad_inputs(cli, popup_eval, popup_log, tmp_path):
    root, _ = popup_eval
    not_synthetic = tmp_path / "log"
    not_synthetic.mkdir()
    result = cli("map-eval", root / "map", not_synthetic, "--out", tmp_path / "o")
    assert_one_line_error(result, "gt_voxels.parquet")
    assert_one_line_error(
        cli("map-eval", tmp_path / "nomap", not_synthetic, "--out", tmp_path / "o"), "no such map"
    )
    meta = yaml.safe_load((root / "map" / "map.yaml").read_text())
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    (wrong / "voxels.parquet").write_bytes((root / "map" / "voxels.parquet").read_bytes())
    (wrong / "map.yaml").write_text(yaml.safe_dump({**meta, "voxel_size": 0.5}))
    result = cli("map-eval", wrong, popup_log, "--out", tmp_path / "o")
    assert_one_line_error(result, "voxel size 0.5")
    assert not (tmp_path / "o").exists()


def test_reverse_degradation_compares_the_maps_after_scans_not_the_water_pass():
    """The stereo water plane is fused once after the last scan.

    A voxel it changes was not changed by the reverse. Degradation compares the map just before
    the reverse with the map after the last scan (both scan by scan), so a change made only by
    the water pass (here: voxel 2, obstacle before and after the drive, water in the final map)
    is not counted, while one made during the reverse (voxel 1) is.
    """
    import pandas as pd

    from fewshot_seg.mapping.map_eval import _Replay, _score

    classes = ("ground", "grass", "vegetation", "obstacle", "water", "sky")
    index = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    truth = pd.DataFrame({"ix": index[:, 0], "iy": index[:, 1], "iz": index[:, 2]})
    truth["class"] = [0, 2, 3, 0]
    replay = _Replay(hazard_index=np.zeros((0, 3), np.int64), snapshot_scan=4, gt_index=index)
    replay.snapshot = np.array([0, 2, 3, 0], np.int16)  # all four correct before the reverse
    replay.end = np.array([0, 0, 3, 0], np.int16)  # the reverse turned voxel 1 into ground
    final = truth.copy()
    final["class"] = [0, 0, 4, 0]  # ... and the water plane then made voxel 2 water
    score = _score("range", final, truth, classes, replay, None)
    assert score.reverse_degraded_fraction == pytest.approx(1 / 4)
    assert score.iou["water"] == 0.0  # the final map (with the plane) is what IoU scores


def test_prealarm_is_the_rock_marked_before_the_camera_shows_it():
    """Pre-alarm: the largest share obstacle at a scan before the rock first shows.

    Four close-seen rock voxels; the rock first shows in the camera at scan 3. At scan 1 two
    of them are obstacle (views through the bush, a false alarm, even though they are
    vegetation again at scan 2): pre-alarm 0.5. Marks from scan 3 on are seen, not alarms;
    the response counts from the first close view (scan 4), where 3 of 4 are obstacle.
    """
    import pandas as pd

    from fewshot_seg.mapping.map_eval import _Replay, _score

    classes = ("ground", "grass", "vegetation", "obstacle", "water", "sky")
    VEG, OBS = 2, 3
    index = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    truth = pd.DataFrame({"ix": index[:, 0], "iy": index[:, 1], "iz": index[:, 2], "class": OBS})
    history = [
        [VEG, -1, -1, VEG],
        [OBS, OBS, -1, VEG],
        [VEG, VEG, VEG, VEG],
        [OBS, OBS, VEG, VEG],
        [OBS, OBS, OBS, VEG],
        [OBS, OBS, OBS, OBS],
    ]
    replay = _Replay(hazard_index=index, snapshot_scan=None, gt_index=index, hazard_first_seen=3)
    replay.hazard_classes = {scan: np.array(row, np.int16) for scan, row in enumerate(history)}
    score = _score("range", truth, truth, classes, replay, first_close=4, hazard_class=OBS)
    assert score.hazard_prealarm_fraction == 0.5
    assert score.hazard_response_frames == 0
    # Nothing marked before the rock shows: no pre-alarm, whatever comes after.
    replay.hazard_classes[1] = np.array([VEG, VEG, -1, VEG], np.int16)
    score = _score("range", truth, truth, classes, replay, first_close=4, hazard_class=OBS)
    assert score.hazard_prealarm_fraction == 0.0
    # Without the scenario's visibility there is no pre-alarm to score.
    replay.hazard_first_seen = None
    score = _score("range", truth, truth, classes, replay, first_close=4, hazard_class=OBS)
    assert score.hazard_prealarm_fraction is None


def test_voxel_iou_is_the_pixel_metrics_iou():
    """One IoU: voxels scored as map-eval scores them equal the ConfusionMatrix of eval."""
    import torch

    from fewshot_seg.core.metric import ConfusionMatrix

    rng = np.random.default_rng(4)
    truth = rng.integers(0, 5, 400)
    pred = np.where(rng.random(400) < 0.7, truth, rng.integers(-1, 5, 400))  # -1: no voxel
    matrix = ConfusionMatrix(5, threshold=0.0)
    matrix.update_predictions(torch.from_numpy(pred), torch.from_numpy(truth))
    iou, union = label_iou(pred, truth, 5)
    np.testing.assert_allclose(iou, matrix.iou())
    assert union.sum() > len(truth)  # false positives and negatives both counted
