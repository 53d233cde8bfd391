"""The files of ``fewshot select``'s output folder that other commands read back.

``selection.csv`` (one row per pick: rank, frame, ``stamp_ns``, the signals, score, reason,
why) and ``select.yaml`` (what was selected from and how: source, camera, checkpoint, budget,
the config, the events). The pictures and pre-annotations beside them are written by
:mod:`fewshot_seg.select.outputs`. ``fewshot synth frames-to-dataset --frames`` takes such a
folder, or any CSV with a ``stamp_ns`` column (:func:`read_frame_list`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.events import read_events

SELECTION_CSV = "selection.csv"
SELECT_YAML = "select.yaml"


def write_selection_csv(root: str | os.PathLike[str], selection: pd.DataFrame) -> None:
    """``ROOT/selection.csv`` (floats to 6 significant digits; the caller's atomic folder)."""
    selection.to_csv(Path(root) / SELECTION_CSV, index=False, float_format="%.6g")


def write_select_yaml(root: str | os.PathLike[str], meta: Mapping[str, Any]) -> None:
    """``ROOT/select.yaml`` (the caller's atomic folder: a plain write)."""
    (Path(root) / SELECT_YAML).write_text(yaml.safe_dump(dict(meta), sort_keys=False))


def read_select_yaml(root: str | os.PathLike[str]) -> dict[str, Any]:
    """``ROOT/select.yaml`` as a mapping (empty when the folder has none).

    Raises:
        FewshotError: the file is not YAML or not a mapping.
    """
    path = Path(root) / SELECT_YAML
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise FewshotError(path, f"malformed YAML: {exc}") from None
    if not isinstance(data, dict):
        raise FewshotError(path, "expected a YAML mapping at the top level")
    return data


@dataclass(frozen=True)
class FrameList:
    """Frames of one log camera, by stamp.

    Attributes:
        stamps: (N,) int64 ns, in the list's order.
        camera: the camera they belong to (None: the log's first camera).
    """

    stamps: np.ndarray
    camera: str | None = None


def read_frame_list(path: str | os.PathLike[str]) -> FrameList:
    """The frames of a ``fewshot select`` output folder or of any CSV with ``stamp_ns``.

    Of a folder: its ``selection.csv``, and the camera of its ``select.yaml``.

    Raises:
        FewshotError: no such file, no ``stamp_ns`` column, a stamp that is not a
            non-negative integer, a stamp listed twice.
    """
    path = Path(path)
    camera = None
    if path.is_dir():
        camera = read_select_yaml(path).get("camera")
        path = path / SELECTION_CSV
    if not path.is_file():
        raise FewshotError(path, "no such file (expected a select output folder or a CSV)")
    # read_events validates every stamp (and names the row); it also sorts and drops
    # duplicates, so the order and the count are taken from the raw column here.
    checked = read_events(path)
    raw = pd.read_csv(path, dtype=str, keep_default_na=False)["stamp_ns"].str.strip()
    stamps = raw.astype(np.int64).to_numpy()
    if len(checked) != len(stamps):
        twice = raw[raw.duplicated()].iloc[0]
        raise FewshotError(path, f"stamp_ns {twice} is listed twice")
    return FrameList(stamps, None if camera is None else str(camera))
