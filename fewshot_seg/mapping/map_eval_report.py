"""The files of ``fewshot map-eval``: ``map_metrics.json``, ``map_metrics.md``, and where they go.

The scores themselves are :mod:`fewshot_seg.mapping.map_eval` (synthetic truth) and
:mod:`fewshot_seg.mapping.map_eval_lidar` (labelled LiDAR scans).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from fewshot_seg.core.atomic import atomic_directory, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.mapping.map_eval import HAZARD_MARKED_SHARE, MapScore


def _cell(value: Any, digits: int = 1) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def scores_markdown(scores: list[MapScore]) -> str:
    """The map table: one row per fusion method."""
    classes = list(scores[0].iou)
    header = ["fusion", *classes, "mIoU", "coverage %", "hazard response (scans)",
              "hazard obstacle %", "hazard pre-alarm %", "degraded after reverse %"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    for s in scores:
        hazard = s.hazard_obstacle_fraction
        prealarm = s.hazard_prealarm_fraction
        degraded = s.reverse_degraded_fraction
        row = [
            s.method,
            *(_cell(s.iou[c]) for c in classes),
            _cell(s.miou),
            _cell(100 * s.coverage),
            _cell(s.hazard_response_frames),
            _cell(None if hazard is None else 100 * hazard),
            _cell(None if prealarm is None else 100 * prealarm),
            _cell(None if degraded is None else 100 * degraded, 2),
        ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def refuse_eval_output_over_inputs(
    out: str | os.PathLike[str], map_path: str | os.PathLike[str], log_path: str | os.PathLike[str]
) -> None:
    """Refuse an ``--out`` that would touch the map or the log it scores.

    The log is an input like any other (nothing may be written inside it). The map folder is
    one too, but its ``eval/`` sub-folder is where users keep its scores (``--out MAP/eval``):
    a folder inside the map is accepted while it does not exist yet or holds an earlier
    ``map_metrics.json``, so ``--overwrite`` can only ever replace an earlier evaluation.

    Raises:
        FewshotError: naming ``out`` and the input it would touch.
    """
    refuse_output_inside_inputs(out, [log_path])
    target, source = Path(out).resolve(), Path(map_path).resolve()
    if not target.is_relative_to(source) or target == source:
        refuse_output_inside_inputs(out, [map_path])
        return
    if target.exists() and not (target / "map_metrics.json").is_file():
        raise FewshotError(
            out, f"lies inside the input map {map_path} and is not an earlier evaluation "
            "(no map_metrics.json): choose another output",
        )  # fmt: skip


def write_map_eval(
    scores: list,
    out: str | os.PathLike[str],
    *,
    map_path: str | os.PathLike[str],
    log_path: str | os.PathLike[str],
    overwrite: bool = False,
) -> Path:
    """Write ``map_metrics.json`` and ``map_metrics.md`` into the folder ``out``, atomically.

    The JSON has the evaluated map's scores at the top level and every method under
    ``methods``.

    ``scores``: :class:`MapScore` (synthetic truth) or ``LidarScore`` (LiDAR labels), as
    :func:`evaluate_map` returns them.
    """
    from fewshot_seg.mapping.map_eval_lidar import LidarScore, lidar_markdown

    first = asdict(scores[0])
    lidar = isinstance(scores[0], LidarScore)
    document = {
        "map": str(Path(map_path).resolve()),
        "log": str(Path(log_path).resolve()),
        **({} if lidar else {"truth": "voxels"}),
        **{k: first[k] for k in first if k != "method"},
        "fusion": scores[0].method,
        **({} if lidar else {"hazard_marked_share": HAZARD_MARKED_SHARE}),
        "methods": {s.method: asdict(s) for s in scores},
    }
    if lidar:
        table = lidar_markdown(scores)
    else:
        table = (
            "Voxel IoU (%) against the synthetic ground truth; hazard response and reverse "
            "degradation from a scan-by-scan replay of the log.\n\n" + scores_markdown(scores)
        )
    with atomic_directory(out, overwrite=overwrite) as tmp:
        (tmp / "map_metrics.json").write_text(json.dumps(document, indent=2) + "\n")
        (tmp / "map_metrics.md").write_text(table)
    return Path(out)
