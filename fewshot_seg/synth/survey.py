"""`fewshot synth log --scenario survey`: a day's survey drive whose selection truth is known.

Segments driven one after the other into one log folder (docs/formats.md, "The robot log"),
written by one :class:`~fewshot_seg.formats.logs.writer.LogWriter`:

1. ``popup`` in the seen biome (the vehicle stops before a rock and backs out: one reverse),
   with a safety driver's take-over (an intervention) halfway through its approach;
2. ``popup`` in the seen biome again, another world (another reverse);
3. ``drive`` in the novel biome (a biome the checkpoint never saw), or, without a novel
   biome, in the seen biome again (a survey of one biome: the label-efficiency experiment's
   drive through a new biome, :mod:`fewshot_seg.workflows.frame_selection`).

Each segment is simulated as :func:`fewshot_seg.synth.log.write_synth_log` simulates a drive
(same seed, same frames) and written under new stamps: a segment starts ``SEGMENT_GAP_NS``
after the previous one ended, and its positions (as the log writes them,
:data:`~fewshot_seg.synth.log.POSE_DIGITS` digits) are shifted, orientations kept, so that it
starts exactly where the previous one ended. Velocity from the poses
therefore shows the reverses and nothing at the joins (the vehicle stands still across a gap).

``gt_voxels.parquet`` is left out: the segments are different worlds laid over the same ground
(each popup ends where it started), so their ground-truth voxels cannot be merged into one
truth. The per-frame ground truth ``gt/front/<ns>.png`` is kept.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.events import EVENTS_FOLDER
from fewshot_seg.formats.logs.writer import LogWriter
from fewshot_seg.synth.biomes import biome_reference, get_biome
from fewshot_seg.synth.log import (
    POSE_DIGITS,
    START_NS,
    LogOptions,
    drive_into,
    drive_totals,
    hazard_events,
    options_yaml,
    plan_drive,
)
from fewshot_seg.synth.scenarios import make_scenario

#: Time between the last stamp of a segment and the first of the next (ns).
SEGMENT_GAP_NS = 1_000_000_000
#: Where in the first segment's approach the safety driver takes over (share of the scans
#: before its reverse): on the open trail, well before the rock comes into view.
INTERVENTION_AT = 0.4


@dataclass(frozen=True)
class Segment:
    """One drive of the survey: which scenario, in which biome, and whether it is novel."""

    scenario: str
    biome: str
    seed: int
    novel: bool


def survey_segments(seen_biome: str, novel_biome: str | None, seed: int) -> list[Segment]:
    """The segments of the survey, in driving order (their seeds derived from ``seed``).

    Without ``novel_biome`` the last drive is in ``seen_biome`` too.
    """

    def derived(index: int) -> int:
        # Distinct worlds per segment, and no segment shared between two survey seeds.
        return zlib.crc32(f"survey/{int(seed)}/{index}".encode()) & 0x7FFFFFFF

    return [
        Segment("popup", seen_biome, derived(0), False),
        Segment("popup", seen_biome, derived(1), False),
        Segment("drive", novel_biome or seen_biome, derived(2), novel_biome is not None),
    ]


def _check_biomes(seen_biome: str, novel_biome: str | None) -> tuple[str, str | None]:
    """The two biomes' references (:func:`~fewshot_seg.synth.biomes.biome_reference`).

    Raises:
        FewshotError: an unknown biome or a bad biome file (``--novel-biome`` named for the
            novel one), or the same biome twice (by name).
    """
    seen = biome_reference(seen_biome)
    seen_name = get_biome(seen).name
    if novel_biome is None:
        return seen, None
    try:
        novel = biome_reference(novel_biome)
        novel_name = get_biome(novel).name
    except FewshotError as exc:
        raise FewshotError("--novel-biome", exc.message) from None
    if novel_name == seen_name:
        raise FewshotError("--novel-biome", f"must differ from --biome ({seen_name})")
    return seen, novel


def _as_written(values: np.ndarray, digits: int) -> np.ndarray:
    """``values`` as a CSV of ``digits`` significant digits reads back (float64)."""
    return np.array([float(f"{v:.{digits}g}") for v in np.ravel(values)]).reshape(values.shape)


@dataclass
class _Survey:
    """The survey so far: where the last segment ended, and what scenario.yaml lists."""

    end_ns: int = START_NS - SEGMENT_GAP_NS
    end_xyz: np.ndarray | None = None
    entries: list[dict[str, Any]] = field(default_factory=list)
    reverses: list[int] = field(default_factory=list)
    interventions: list[int] = field(default_factory=list)
    stamps: list[np.ndarray] = field(default_factory=list)


def _drive_segment(
    log: LogWriter,
    survey: _Survey,
    index: int,
    segment: Segment,
    options: LogOptions,
    progress: Callable[[int, int], None] | None,
) -> None:
    """Simulate one segment into ``log``, after the segments before it (``survey``)."""
    drive = plan_drive(segment.scenario, segment.biome, seed=segment.seed, options=options)
    calibration = drive.calibration(labels=options.labels)
    if log.calibration is None:
        log.calibration = calibration
    elif calibration.to_dict() != log.calibration.to_dict():
        raise RuntimeError("segments with different calibrations (a survey bug)")
    shift_ns = survey.end_ns + SEGMENT_GAP_NS - int(drive.stamps[0])
    stamps = drive.stamps + shift_ns
    record = drive_into(
        log,
        drive,
        scenario=segment.scenario,
        seed=segment.seed,
        options=options,
        stamps=stamps,
        ground_truth=False,
        progress=progress,
    )
    xyz, quats = drive.track()
    xyz = _as_written(xyz, POSE_DIGITS)
    shift_m = np.zeros(3) if survey.end_xyz is None else survey.end_xyz - xyz[0]
    log.add_poses(stamps, xyz + shift_m, quats)
    entry: dict[str, Any] = {
        "scenario": segment.scenario,
        "biome": get_biome(segment.biome).name,
        "seed": int(segment.seed),
        "novel": bool(segment.novel),
        "scans": int(len(stamps)),
        "first_stamp_ns": int(stamps[0]),
        "last_stamp_ns": int(stamps[-1]),
        "stamp_offset_ns": int(shift_ns),
        "offset_m": [float(v) for v in shift_m],
    }
    if "hazard" in drive.scene.meta:  # popup: the reverse, and where the rock came into view
        events = hazard_events(drive.scene, stamps, record.close_first)
        entry["reverse_stamp_ns"] = events["reverse_scan"]["stamp_ns"]
        entry["first_close_stamp_ns"] = events["first_close_scan"]["stamp_ns"]
        survey.reverses.append(entry["reverse_stamp_ns"])
        if index == 0:
            take_over = int(events["reverse_scan"]["index"] * INTERVENTION_AT)
            survey.interventions.append(int(stamps[take_over]))
    survey.entries.append(entry)
    survey.stamps.append(stamps)
    survey.end_ns, survey.end_xyz = int(stamps[-1]), xyz[-1] + shift_m


def write_survey_log(
    out: str | os.PathLike[str],
    *,
    seen_biome: str,
    novel_biome: str | None,
    seed: int,
    options: LogOptions = LogOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Simulate a survey (two popups in ``seen_biome``, a drive in ``novel_biome``) as one log.

    Args:
        out: the log folder to create (written atomically).
        seen_biome: the biome of the first two segments (the one a checkpoint was trained on).
        novel_biome: the biome of the last segment; must differ from ``seen_biome``. None:
            a survey of one biome (the last segment in ``seen_biome``, ``novel: false``,
            ``novel_segment`` and ``novel_biome`` null).
        seed: everything is a function of it (same seed, same bytes).
        options: sensor options, as for :func:`write_synth_log` (``voxel_size`` is unused:
            no ground-truth voxels are written).
        overwrite: replace an existing ``out``.
        progress: called as ``progress(scans done, scans total)``.

    Returns:
        The contents of ``scenario.yaml``: ``segments`` (scenario, biome, seed, novel, scans,
        first/last_stamp_ns, stamp_offset_ns, offset_m), ``reverses`` and ``interventions``
        (lists of stamp_ns), ``novel_segment`` ({first_stamp_ns, last_stamp_ns}),
        ``seen_biome``, ``novel_biome`` and the log's totals.

    Raises:
        FewshotError: an unknown biome, the same biome twice, bad options, ``out`` exists.
    """
    seen, novel = _check_biomes(seen_biome, novel_biome)
    segments = survey_segments(seen, novel, seed)
    # World generation is cheap next to rendering: build each scenario once here only to
    # know the scans of the whole survey for the progress report.
    counts = [
        len(make_scenario(s.scenario, get_biome(s.biome), seed=s.seed, rate_hz=options.rate_hz).x)
        for s in segments
    ]
    survey = _Survey()
    with LogWriter(out, overwrite=overwrite, pose_digits=POSE_DIGITS) as log:
        for k, segment in enumerate(segments):
            report = None if progress is None else _offset(progress, sum(counts[:k]), sum(counts))
            _drive_segment(log, survey, k, segment, options, report)
        log.write_events("interventions", np.array(survey.interventions, dtype=np.int64))
        meta = _survey_yaml(survey, seen, novel, seed, options)
        log.sidecar("scenario.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return meta


def _survey_yaml(
    survey: _Survey, seen: str, novel: str | None, seed: int, options: LogOptions
) -> dict[str, Any]:
    """``scenario.yaml`` of the survey: its segments and the selection truth."""
    novel_entry = next((e for e in survey.entries if e["novel"]), None)
    stamps = np.concatenate(survey.stamps)
    return {
        "scenario": "survey",
        "seen_biome": get_biome(seen).name,
        "novel_biome": None if novel is None else get_biome(novel).name,
        **drive_totals(seed, stamps, options),
        "segment_gap_ns": SEGMENT_GAP_NS,
        "segments": survey.entries,
        "reverses": survey.reverses,
        "interventions": survey.interventions,
        "novel_segment": None
        if novel_entry is None
        else {
            "first_stamp_ns": novel_entry["first_stamp_ns"],
            "last_stamp_ns": novel_entry["last_stamp_ns"],
        },
        "events": {"interventions": f"{EVENTS_FOLDER}/interventions.csv"},
        "gt_voxels": None,
        "options": options_yaml(options),
    }


def _offset(
    progress: Callable[[int, int], None], before: int, total: int
) -> Callable[[int, int], None]:
    """A segment's ``progress(done, scans)`` as the survey's ``progress(done, total)``."""
    return lambda done, _scans: progress(before + done, total)
