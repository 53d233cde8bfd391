"""`fewshot synth log --scenario survey`: a day's survey drive whose selection truth is known.

Segments driven one after the other and merged into one log folder (DESIGN section 8):

1. ``popup`` in the seen biome (the vehicle stops before a rock and backs out: one reverse),
   with a safety driver's take-over (an intervention) halfway through its approach;
2. ``popup`` in the seen biome again, another world (another reverse);
3. ``drive`` in the novel biome (a biome the checkpoint never saw), or, without a novel
   biome, in the seen biome again (a survey of one biome: the label-efficiency experiment's
   drive through a new biome, :mod:`fewshot_seg.workflows.frame_selection`).

Each segment is written by :func:`fewshot_seg.synth.log.write_synth_log` into a scratch folder
inside the output's temporary folder and its files are moved into place under new stamps: a
segment starts ``SEGMENT_GAP_NS`` after the previous one ended, and its positions are shifted
(orientations kept) so that it starts where the previous one ended. Velocity from the poses
therefore shows the reverses and nothing at the joins (the vehicle stands still across a gap).

``gt_voxels.parquet`` is left out: the segments are different worlds laid over the same ground
(each popup ends where it started), so their ground-truth voxels cannot be merged into one
truth. The per-frame ground truth ``gt/front/<ns>.png`` is kept.
"""

from __future__ import annotations

import os
import shutil
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.atomic import atomic_directory
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.folder import EVENTS_FOLDER, write_events
from fewshot_seg.synth.biomes import get_biome
from fewshot_seg.synth.log import START_NS, LogOptions, stamped_folders, write_synth_log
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
    """The segments of the survey, in driving order (their seeds derived from ``seed``);
    without ``novel_biome`` the last drive is in ``seen_biome`` too.
    """

    def derived(index: int) -> int:
        # Distinct worlds per segment, and no segment shared between two survey seeds.
        return zlib.crc32(f"survey/{int(seed)}/{index}".encode()) & 0x7FFFFFFF

    return [
        Segment("popup", seen_biome, derived(0), False),
        Segment("popup", seen_biome, derived(1), False),
        Segment("drive", novel_biome or seen_biome, derived(2), novel_biome is not None),
    ]


def write_survey_log(
    out: str | os.PathLike[str],
    seen_biome: str,
    novel_biome: str | None,
    seed: int,
    options: LogOptions = LogOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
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
    seen = get_biome(seen_biome).name
    novel = None
    if novel_biome is not None:
        try:
            novel = get_biome(novel_biome).name
        except FewshotError as exc:
            raise FewshotError("--novel-biome", exc.message) from None
        if novel == seen:
            raise FewshotError("--novel-biome", f"must differ from --biome ({seen})")
    segments = survey_segments(seen, novel, seed)
    # World generation is cheap next to rendering: build each scenario once here only to
    # know the scans of the whole survey for the progress report.
    counts = [
        len(make_scenario(s.scenario, get_biome(s.biome), s.seed, options.rate_hz).x)
        for s in segments
    ]
    total = sum(counts)
    poses: list[pd.DataFrame] = []
    entries: list[dict] = []
    reverses: list[int] = []
    interventions: list[int] = []
    calibration: str | None = None
    end_ns, end_xyz = START_NS - SEGMENT_GAP_NS, None
    with atomic_directory(out, overwrite=overwrite) as root:
        stamped = stamped_folders(options)
        for sub in stamped:
            (root / sub).mkdir(parents=True)
        for k, segment in enumerate(segments):
            scratch = root / f".segment{k}"
            report = None if progress is None else _offset(progress, sum(counts[:k]), total)
            meta = write_synth_log(
                scratch,
                segment.scenario,
                segment.biome,
                segment.seed,
                options,
                progress=report,
            )
            table = pd.read_csv(scratch / "poses.csv")
            stamps = table["stamp_ns"].to_numpy(np.int64)
            shift_ns = end_ns + SEGMENT_GAP_NS - int(stamps[0])
            xyz = table[["x", "y", "z"]].to_numpy(np.float64)
            shift_m = np.zeros(3) if end_xyz is None else end_xyz - xyz[0]
            table["stamp_ns"] = stamps + shift_ns
            table[["x", "y", "z"]] = xyz + shift_m
            _move_stamped(scratch, root, shift_ns, stamped)
            text = (scratch / "log.yaml").read_text()
            if calibration is None:
                calibration = text
            elif text != calibration:
                raise RuntimeError("segments with different calibrations (a survey bug)")
            new = stamps + shift_ns
            entry = {
                "scenario": segment.scenario,
                "biome": segment.biome,
                "seed": int(segment.seed),
                "novel": bool(segment.novel),
                "scans": int(len(new)),
                "first_stamp_ns": int(new[0]),
                "last_stamp_ns": int(new[-1]),
                "stamp_offset_ns": int(shift_ns),
                "offset_m": [float(v) for v in shift_m],
            }
            if "events" in meta:  # popup: the reverse, and where the rock came into view
                reverse = int(meta["events"]["reverse_scan"]["stamp_ns"]) + shift_ns
                entry["reverse_stamp_ns"] = reverse
                entry["first_close_stamp_ns"] = (
                    int(meta["events"]["first_close_scan"]["stamp_ns"]) + shift_ns
                )
                reverses.append(reverse)
                if k == 0:
                    take_over = int(meta["events"]["reverse_scan"]["index"] * INTERVENTION_AT)
                    interventions.append(int(new[take_over]))
            entries.append(entry)
            poses.append(table)
            shutil.rmtree(scratch)
            end_ns, end_xyz = int(new[-1]), xyz[-1] + shift_m

        (root / "log.yaml").write_text(calibration or "")
        merged = pd.concat(poses, ignore_index=True)
        merged.to_csv(root / "poses.csv", index=False, float_format="%.9g")
        write_events(root / EVENTS_FOLDER / "interventions.csv", np.array(interventions))
        novel_entry = next((e for e in entries if e["novel"]), None)
        stamps_all = merged["stamp_ns"].to_numpy(np.int64)
        survey = {
            "scenario": "survey",
            "seen_biome": seen,
            "novel_biome": novel,
            "seed": int(seed),
            "scans": int(len(stamps_all)),
            "rate_hz": float(options.rate_hz),
            "first_stamp_ns": int(stamps_all[0]),
            "last_stamp_ns": int(stamps_all[-1]),
            "ontology": "offroad6",
            "segment_gap_ns": SEGMENT_GAP_NS,
            "segments": entries,
            "reverses": reverses,
            "interventions": interventions,
            "novel_segment": None
            if novel_entry is None
            else {
                "first_stamp_ns": novel_entry["first_stamp_ns"],
                "last_stamp_ns": novel_entry["last_stamp_ns"],
            },
            "events": {"interventions": f"{EVENTS_FOLDER}/interventions.csv"},
            "gt_voxels": None,
            "options": {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()
            },
        }
        (root / "scenario.yaml").write_text(yaml.safe_dump(survey, sort_keys=False))
    return survey


def _offset(
    progress: Callable[[int, int], None], before: int, total: int
) -> Callable[[int, int], None]:
    """A segment's ``progress(done, scans)`` as the survey's ``progress(done, total)``."""
    return lambda done, _scans: progress(before + done, total)


def _move_stamped(scratch: Path, root: Path, shift_ns: int, stamped: tuple[str, ...]) -> None:
    """Move a segment's sensor files (the ``stamped`` folders) into the survey under their
    shifted stamps (renames on one file system: nothing is copied).
    """
    for sub in stamped:
        for path in (scratch / sub).iterdir():
            stamp = int(path.stem)
            os.replace(path, root / sub / f"{stamp + shift_ns}{path.suffix}")
