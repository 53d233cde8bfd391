"""``metrics.json``, the figures of an evaluation report: its one writer and its one reader.

The report folder (``fewshot eval --out``, an experiment's ``runs/<cell>/eval``) holds more
(``per_class.csv``, ``table.md``, the confusion matrix, samples), written by
:mod:`fewshot_seg.evaluate.report`; ``metrics.json`` is the part other commands read back
(an experiment's status and tables, the demo's summary), so it is read here only.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fewshot_seg.core.errors import FewshotError

METRICS_JSON = "metrics.json"
#: Keys every ``metrics.json`` has (docs/evaluation.md lists them all).
REQUIRED_KEYS = ("ontology", "classes", "iou", "miou")


def metrics_path(report: str | os.PathLike[str]) -> Path:
    """``REPORT/metrics.json``."""
    return Path(report) / METRICS_JSON


def write_eval_metrics(report: str | os.PathLike[str], metrics: Mapping[str, Any]) -> None:
    """Write ``metrics.json`` into ``report`` (the caller's atomic folder: a plain write)."""
    metrics_path(report).write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")


def read_eval_metrics(report: str | os.PathLike[str]) -> dict[str, Any]:
    """The figures of the report folder ``report``.

    Raises:
        FewshotError: at the file: missing, not JSON, not a mapping, or without one of
            :data:`REQUIRED_KEYS`.
    """
    path = metrics_path(report)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FewshotError(path, "no such file (the evaluation did not finish)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FewshotError(path, f"not a readable metrics file: {exc}") from None
    if not isinstance(data, dict):
        raise FewshotError(path, "expected a JSON object")
    missing = [key for key in REQUIRED_KEYS if key not in data]
    if missing:
        raise FewshotError(path, f"no {', '.join(missing)}: not an evaluation report's metrics")
    return data
