"""`fewshot synth log --scenario survey`.

A log whose selection truth is known (reverses, an intervention, a novel-biome segment), as the
acceptance test of `fewshot select` needs it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import SURVEY_BIOMES, assert_one_line_error, run_cli, tree_digest

from fewshot_seg.formats.images import read_label, read_rgb
from fewshot_seg.formats.logs.folder import LogFolder
from fewshot_seg.synth.biomes import TRAIL, get_biome
from fewshot_seg.synth.log import LogOptions
from fewshot_seg.synth.survey import SEGMENT_GAP_NS, survey_segments, write_survey_log

SEEN, NOVEL = SURVEY_BIOMES
#: The reverse rule of `fewshot select` (issue 8): moving backwards below this speed ...
REVERSE_SPEED = -0.2
#: ... for at least this long.
REVERSE_MIN_S = 0.5


@pytest.fixture(scope="module")
def survey(survey_log) -> tuple[Path, dict]:
    return survey_log, yaml.safe_load((survey_log / "scenario.yaml").read_text())


def heading_velocity(log: LogFolder) -> tuple[np.ndarray, np.ndarray]:
    """(stamps[1:], velocity along the heading (m/s)) by backward differences of the poses."""
    stamps = log.poses.stamps
    xyz, q = log.poses.translations, log.poses.quaternions
    # The vehicle's x axis in the world: first column of the rotation of (qx, qy, qz, qw).
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    forward = np.c_[1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)]
    step = np.diff(xyz, axis=0)
    dt = np.diff(stamps) * 1e-9
    return stamps[1:], np.einsum("ij,ij->i", step, forward[1:]) / dt


def reverse_starts(stamps: np.ndarray, v: np.ndarray, min_s: float) -> list[int]:
    """First stamp of every run of v < REVERSE_SPEED lasting at least ``min_s``.

    v[i] is the speed from stamps[i - 1] to stamps[i].
    """
    back = np.r_[False, v < REVERSE_SPEED, False].astype(np.int8)
    edges = np.flatnonzero(np.diff(back))
    starts, ends = edges[::2], edges[1::2] - 1
    return [
        int(stamps[a])
        for a, b in zip(starts, ends, strict=True)
        if (stamps[b] - stamps[max(a - 1, 0)]) * 1e-9 >= min_s
    ]


def frames_of(log: LogFolder, first: int, last: int) -> np.ndarray:
    stamps = log.cameras["front"].stamps
    return stamps[(stamps >= first) & (stamps <= last)]


@pytest.mark.slow
def test_survey_is_one_log_with_joined_segments(survey):
    root, meta = survey
    log = LogFolder(root)
    stamps = log.poses.stamps
    assert (np.diff(stamps) > 0).all()
    assert meta["scans"] == len(stamps) == log.num_scans()
    for stream in (log.cameras, log.semantics, log.stereo):
        np.testing.assert_array_equal(stream["front"].stamps, stamps)
    np.testing.assert_array_equal(
        sorted(int(p.stem) for p in (root / "gt/front").iterdir()), stamps
    )
    assert not (root / "gt_voxels.parquet").exists()
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # no scratch left

    segments = meta["segments"]
    assert [(s["scenario"], s["biome"], s["novel"]) for s in segments] == [
        ("popup", SEEN, False),
        ("popup", SEEN, False),
        ("drive", NOVEL, True),
    ]
    assert len({s["seed"] for s in segments}) == 3
    assert segments[0]["first_stamp_ns"] == stamps[0]
    assert segments[-1]["last_stamp_ns"] == stamps[-1]
    assert sum(s["scans"] for s in segments) == len(stamps)
    for before, after in zip(segments, segments[1:], strict=False):
        assert after["first_stamp_ns"] - before["last_stamp_ns"] == SEGMENT_GAP_NS
        # Positions continue: the vehicle starts a segment where it ended the previous one.
        i = int(np.searchsorted(stamps, after["first_stamp_ns"]))
        assert np.linalg.norm(log.poses.translations[i] - log.poses.translations[i - 1]) < 1e-4
    novel = next(s for s in segments if s["novel"])
    assert meta["novel_segment"] == {
        "first_stamp_ns": novel["first_stamp_ns"],
        "last_stamp_ns": novel["last_stamp_ns"],
    }
    assert (meta["seen_biome"], meta["novel_biome"]) == (SEEN, NOVEL)


@pytest.mark.slow
def test_velocity_shows_the_listed_reverses_and_no_others(survey):
    root, meta = survey
    log = LogFolder(root)
    stamps, v = heading_velocity(log)
    assert reverse_starts(stamps, v, REVERSE_MIN_S) == meta["reverses"]
    # Not even a short backwards step anywhere else (a join, a bump of the terrain).
    assert reverse_starts(stamps, v, 0.0) == meta["reverses"]
    assert len(meta["reverses"]) == 2
    popups = [s for s in meta["segments"] if s["scenario"] == "popup"]
    assert meta["reverses"] == [s["reverse_stamp_ns"] for s in popups]
    for reverse, seg in zip(meta["reverses"], popups, strict=True):
        assert seg["first_stamp_ns"] < reverse < seg["last_stamp_ns"]
        # The vehicle stood still before backing out (it stopped before the rock).
        i = int(np.searchsorted(stamps, reverse))
        assert abs(v[i - 1]) < 1e-3 and v[i] < REVERSE_SPEED
    # The joins move nothing: no spurious reverse, no jump.
    for seg in meta["segments"][1:]:
        i = int(np.searchsorted(stamps, seg["first_stamp_ns"]))
        assert abs(v[i]) < 1e-3


@pytest.mark.slow
def test_intervention_is_an_event_of_the_log(survey):
    root, meta = survey
    log = LogFolder(root)
    np.testing.assert_array_equal(log.events("interventions"), meta["interventions"])
    assert len(meta["interventions"]) == 1
    (stamp,) = meta["interventions"]
    first = meta["segments"][0]
    # During the first segment's forward drive, well before the rock and its reverse.
    assert first["first_stamp_ns"] < stamp < first["first_close_stamp_ns"] < meta["reverses"][0]
    assert stamp in set(log.cameras["front"].stamps.tolist())
    _, v = heading_velocity(log)
    i = int(np.searchsorted(log.poses.stamps, stamp))
    assert v[i - 1] > 1.0  # driving forward when the safety driver took over


@pytest.mark.slow
def test_novel_segment_is_rendered_in_the_novel_biome(survey):
    root, meta = survey
    log = LogFolder(root)
    palette = {b: np.array(get_biome(b).appearance["trail"].colour, float) for b in (SEEN, NOVEL)}
    assert {seg["biome"] for seg in meta["segments"]} == {SEEN, NOVEL}  # both are checked
    for seg in meta["segments"]:
        frames = frames_of(log, seg["first_stamp_ns"], seg["last_stamp_ns"])
        assert len(frames) == seg["scans"]
        nearest = []
        for stamp in frames[::4]:
            rgb = read_rgb(log.image_path("front", int(stamp)))
            trail = read_label(root / f"gt/front/{stamp}.png") == TRAIL
            colour = np.median(rgb[trail], axis=0)
            nearest.append(min(palette, key=lambda b, c=colour: np.linalg.norm(c - palette[b])))
        # Every frame's trail has the colour of its segment's biome, not the other one's.
        assert set(nearest) == {seg["biome"]}, (seg["biome"], nearest)


@pytest.mark.slow
def test_survey_is_deterministic(tmp_path: Path):
    tiny = LogOptions(size=(48, 32), rate_hz=1.0, azimuth_steps=64)
    calls: list[tuple[int, int]] = []
    meta = write_survey_log(
        tmp_path / "a",
        seen_biome=SEEN,
        novel_biome=NOVEL,
        seed=7,
        options=tiny,
        progress=lambda *a: calls.append(a),
    )
    assert calls[-1] == (meta["scans"], meta["scans"])
    assert [d for d, _ in calls] == list(range(1, meta["scans"] + 1))
    args = ("synth", "log", tmp_path / "b", "--scenario", "survey", "--biome", SEEN)
    tiny_cli = ("--size", "48x32", "--rate", "1", "--azimuth-steps", "64")
    result = run_cli(*args, "--novel-biome", NOVEL, "--seed", "7", *tiny_cli)
    assert result.code == 0, result.stderr
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")
    # Another seed drives other worlds.
    assert {s.seed for s in survey_segments(SEEN, NOVEL, 7)}.isdisjoint(
        {s.seed for s in survey_segments(SEEN, NOVEL, 8)}
    )


def test_survey_bad_options_exit_2(tmp_path: Path):
    out = tmp_path / "log"
    base = ("synth", "log", out, "--biome", SEEN, "--size", "48x32", "--rate", "1")
    assert_one_line_error(
        run_cli(*base, "--scenario", "popup", "--novel-biome", NOVEL), "--novel-biome", "survey"
    )
    assert_one_line_error(
        run_cli(*base, "--scenario", "survey", "--novel-biome", SEEN), "--novel-biome", "differ"
    )
    assert_one_line_error(
        run_cli(*base, "--scenario", "survey", "--novel-biome", "moon"), "--novel-biome", "moon"
    )
    assert_one_line_error(
        run_cli(*base, "--scenario", "survey", "--novel-biome", NOVEL, "--size", "8x8"), "--size"
    )
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder left behind either
