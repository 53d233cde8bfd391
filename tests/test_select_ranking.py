"""`fewshot select` building blocks.

Reverses from poses, event windows, prediction signals, novelty, the combined score and the
greedy picks.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from fewshot_seg.core.geometry import PoseTrack
from fewshot_seg.select.novelty import nearest_distance, novelty, spacing
from fewshot_seg.select.ranking import (
    SIGNALS,
    SelectConfig,
    combined_score,
    load_select_config,
    pick,
    scale_within_drive,
)
from fewshot_seg.select.signals import (
    heading_velocity,
    prediction_signals,
    reverse_events,
    strided_softmax,
    window_before,
)

S = 1_000_000_000  # ns per second


def _track(x: np.ndarray, rate_hz: float, yaw: float = 0.0, noise: float = 0.0) -> PoseTrack:
    """A vehicle on a straight line at ``yaw``, positions ``x`` along it (m) at ``rate_hz``."""
    rng = np.random.default_rng(0)
    stamps = (np.arange(len(x)) * S / rate_hz).astype(np.int64) + 5 * S
    along = np.c_[np.cos(yaw) * x, np.sin(yaw) * x, np.zeros(len(x))]
    along[:, :2] += rng.normal(0, noise, (len(x), 2))
    quat = np.tile([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], (len(x), 1))
    return PoseTrack(stamps, along, quat)


def test_reverse_events_follow_the_heading_not_the_world_axis():
    rate = 10.0
    # forward 3 s at 2 m/s, stop 1 s, back 2 s at 1 m/s, forward again 2 s
    v = np.r_[np.full(30, 2.0), np.zeros(10), np.full(20, -1.0), np.full(20, 2.0)]
    x = np.r_[0.0, np.cumsum(v / rate)]
    for yaw in (0.0, 2.5, -1.9):  # the same drive facing any direction
        track = _track(x, rate, yaw)
        events = reverse_events(track)
        assert len(events) == 1
        start = track.stamps[0] + 4 * S  # 3 s forward + 1 s standing
        assert abs(int(events[0]) - start) <= 0.1 * S + 1
    stamps, velocity = heading_velocity(_track(x, rate, 2.5))
    assert np.allclose(velocity[:29], 2.0) and np.allclose(velocity[41:59], -1.0)


def test_short_or_slow_reverses_and_jitter_are_not_reverses():
    rate = 100.0  # odometry rate: differencing raw samples would amplify the jitter
    x = np.r_[np.linspace(0, 10, 500), np.linspace(10, 9.9, 30), np.linspace(9.9, 20, 500)]
    track = _track(x, rate, 0.3, noise=0.004)
    assert len(reverse_events(track)) == 0  # 0.3 s backwards is shorter than 0.5 s
    creep = np.r_[np.linspace(0, 10, 300), np.linspace(10, 9.9, 200)]  # 0.05 m/s back
    assert len(reverse_events(_track(creep, rate))) == 0
    assert len(reverse_events(_track(creep, rate), speed_mps=-0.04)) == 1


def test_window_before_counts_only_frames_before_an_event():
    frames = np.arange(0, 20) * S // 2  # every 0.5 s
    events = np.array([5 * S, 9 * S])
    value = window_before(frames, events, 2.0)
    seconds = frames / S
    inside = ((seconds >= 3) & (seconds <= 5)) | ((seconds >= 7) & (seconds <= 9))
    assert (value[inside] > 0).all() and (value[~inside] == 0).all()
    assert value[seconds == 5][0] == pytest.approx(1.0)
    assert value[seconds == 3][0] == pytest.approx(0.5)
    assert value[seconds == 4.5][0] > value[seconds == 4][0]  # closer to the event, higher
    assert (window_before(frames, np.zeros(0, np.int64), 2.0) == 0).all()


def test_prediction_signals_hand_computed():
    # 2 images, 3 classes, 2x2 pixels; class 2 is the minority class.
    p = torch.tensor(
        [
            # image 0: every pixel certain; one pixel of class 2
            [[[1.0, 1.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]],
            # image 1: two pixels uniform (unsure), two at 0.6 class 2
            [
                [[1 / 3, 1 / 3], [0.2, 0.2]],
                [[1 / 3, 1 / 3], [0.2, 0.2]],
                [[1 / 3, 1 / 3], [0.6, 0.6]],
            ],
        ]
    )
    signals = prediction_signals(strided_softmax(torch.log(p.clamp_min(1e-30)), 1), 0.5, [2])
    assert signals["uncertainty"].tolist() == pytest.approx([0.0, 0.5])
    assert signals["rarity"].tolist() == pytest.approx([0.25, 0.5])
    h06 = -(0.6 * math.log(0.6) + 2 * 0.2 * math.log(0.2))
    expected = (2 * math.log(3) + 2 * h06) / 4 / math.log(3)
    assert signals["entropy"].tolist() == pytest.approx([0.0, expected], abs=1e-5)


def test_prediction_signals_on_every_other_pixel_match_the_full_image():
    rng = torch.Generator().manual_seed(0)
    coarse = torch.randn(3, 6, 15, 20, generator=rng) * 3
    logits = torch.nn.functional.interpolate(coarse, size=(240, 320), mode="bilinear")
    full = prediction_signals(strided_softmax(logits, stride=1), 0.5, [3, 4])
    fast = prediction_signals(strided_softmax(logits), 0.5, [3, 4])
    assert set(full) == set(fast) == {"uncertainty", "entropy", "rarity"}
    for name in full:
        assert torch.allclose(full[name], fast[name], atol=0.01), name


def test_novelty_is_the_nearest_distance_in_units_of_the_reference_spacing():
    rng = np.random.default_rng(1)
    refs = rng.normal(size=(50, 16))
    queries = np.r_[refs[:5], refs[:1] + 10.0]
    d = nearest_distance(queries, refs, chunk=2)
    assert np.allclose(d[:5], 0.0, atol=1e-3)  # copies of references
    expected = np.linalg.norm(refs - queries[5], axis=1).min()
    assert d[5] == pytest.approx(expected, rel=1e-5)
    pairwise = np.linalg.norm(refs[:, None] - refs[None], axis=2)
    np.fill_diagonal(pairwise, np.inf)
    unit = np.median(pairwise.min(axis=1))
    assert spacing(refs, chunk=7) == pytest.approx(unit, rel=1e-5)
    assert novelty(queries, refs)[5] == pytest.approx(expected / unit, rel=1e-5)
    # Scaling every embedding alike does not change novelty (it is relative to the spacing).
    assert np.allclose(novelty(queries * 3, refs * 3), novelty(queries, refs), rtol=1e-4)
    assert spacing(np.zeros((4, 3))) == 1.0  # all alike: a unit rather than a division by 0


def test_scale_within_drive():
    values = np.r_[np.zeros(50), np.linspace(0, 1, 50)]
    scaled = scale_within_drive(values)
    assert (scaled[:50] == 0).all() and scaled.max() == pytest.approx(1.0)
    assert (scale_within_drive(np.full(10, 0.3)) == 0).all()  # no spread: no evidence
    assert (scale_within_drive(np.full(10, np.nan)) == 0).all()


def test_combined_score_and_reason():
    table = pd.DataFrame({name: np.zeros(4) for name in SIGNALS})
    table["reverse"] = [0.0, 1.0, 0.0, 0.0]
    table["novelty"] = [0.1, 0.1, 0.1, 0.9]
    table["rarity"] = np.nan  # not measured: contributes nothing
    score, reasons = combined_score(table, SelectConfig().weights)
    assert reasons == ["", "reverse", "", "novelty"]
    assert score[1] == pytest.approx(2.0) and score[3] == pytest.approx(1.0)
    assert score[0] == 0 and score[2] == 0


def test_pick_keeps_the_gap_and_spreads_over_clusters():
    rng = np.random.default_rng(2)
    # 40 frames of one scene (high score) and 10 of another (a little lower).
    a = rng.normal(0, 0.01, (40, 8)) + np.eye(8)[0]
    b = rng.normal(0, 0.01, (10, 8)) + np.eye(8)[1]
    embeddings = np.r_[a, b]
    score = np.r_[np.full(40, 1.0), np.full(10, 0.8)] + rng.uniform(0, 0.01, 50)
    stamps = np.arange(50, dtype=np.int64) * S // 5  # 5 Hz
    by_score = pick(score, embeddings, None, budget=6, min_gap_s=0.0, diversity=0.0)
    assert all(i < 40 for i in by_score)  # without diversity: all from the first scene
    diverse = pick(score, embeddings, None, budget=6, min_gap_s=0.0, diversity=0.5)
    assert any(i >= 40 for i in diverse)
    twin_score = np.r_[score, score[:1]]
    twins = pick(
        twin_score,
        np.r_[embeddings, embeddings[:1]],
        None,
        budget=3,
        min_gap_s=0.0,
        diversity=0.0,
        duplicate_distance=0.0,
    )
    assert not {0, 50} <= set(twins)  # frame 50 is frame 0 seen again
    gapped = pick(score, embeddings, stamps, budget=50, min_gap_s=2.0, diversity=0.5)
    times = np.sort(stamps[gapped]) / S
    assert np.diff(times).min() >= 2.0 and len(gapped) <= 10 / 2 + 1
    assert len(set(gapped)) == len(gapped)


def test_default_config_file_matches_the_defaults(tmp_path):
    from fewshot_seg.core.errors import FewshotError

    assert load_select_config("default") == SelectConfig()
    custom = tmp_path / "mine.yaml"
    custom.write_text("weights: {novelty: 3.0}\ndiversity: 0\n")
    config = load_select_config(custom)
    assert config.weights["novelty"] == 3.0 and config.weights["reverse"] == 2.0
    assert config.diversity == 0.0
    custom.write_text("reverse: {speed_mps: -0.5}\npreannotation: {min_area_px: 10}\n")
    config = load_select_config(custom)
    assert config.reverse.speed_mps == -0.5 and config.reverse.min_duration_s == 0.5
    assert config.preannotation.min_area_px == 10 and config.preannotation.epsilon_px == 2.0
    bad_configs = (
        "weights: {speed: 1}",
        "weights: {novelty: -1}",
        "diversity: -1",
        "diversity: yes",
        "windows: 3",
        "windows: {before_s: 3}",
        "threshold: 2",
        "reverse: {speed_mps: 0.3}",
        "rarity_classes: obstacle",
        "colour: red",
    )
    for bad in bad_configs:
        custom.write_text(bad + "\n")
        with pytest.raises(FewshotError):
            load_select_config(custom)


def test_frames_are_batched_by_size_in_order_across_chunks(monkeypatch):
    from pathlib import Path

    from fewshot_seg.select import selection as run

    sizes = [(2, 2)] * 5 + [(3, 3)] * 3 + [(2, 2)] * 2
    monkeypatch.setattr(run, "_read_prepared", lambda _, path: torch.zeros(sizes[int(path.name)]))
    for workers in (0, 2):
        out = list(run._batches(None, [Path(str(i)) for i in range(10)], 4, workers, chunk=6))
        assert [i for indices, _ in out for i in indices] == list(range(10))
        for indices, images in out:
            assert len(indices) == len(images) <= 4
            assert all(sizes[i] == tuple(images.shape[1:]) for i in indices)
