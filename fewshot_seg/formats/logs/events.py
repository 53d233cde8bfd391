"""Events of a log (``events/<name>.csv``): moments of the drive, by name.

An events CSV has a ``stamp_ns`` column of integer nanoseconds (the clock of the log's other
stamps); more columns are allowed and ignored; rows in any order (read sorted, duplicates
dropped); a header-only file means "none happened". ``events/interventions.csv`` holds a
safety driver's take-overs, which ``fewshot select`` mines for frames to label. A user's own
``--interventions FILE.csv`` has the same format. See docs/formats.md ("Events").
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.core.errors import FewshotError

__all__ = ["EVENTS_FOLDER", "check_event_name", "read_events", "write_events"]

EVENTS_FOLDER = "events"
#: Event names are file names (``events/<name>.csv``): no separators, no dots.
EVENT_NAME = re.compile(r"[A-Za-z0-9_-]+")
_INT64_MAX = np.iinfo(np.int64).max


def check_event_name(name: str, where: str | os.PathLike[str]) -> str:
    """``name`` if it can be an event file name (letters, digits, ``_``, ``-``).

    Raises:
        FewshotError: anything else (a path separator, a dot, an empty name), naming ``where``.
    """
    if not isinstance(name, str) or not EVENT_NAME.fullmatch(name):
        raise FewshotError(where, f"event name {name!r}: use letters, digits, '_' or '-'")
    return name


def read_events(path: str | os.PathLike[str]) -> np.ndarray:
    """Read an events CSV: a ``stamp_ns`` column (more columns allowed, and ignored).

    Used for a log's ``events/<name>.csv`` and for a user's own file (``--interventions``).

    Returns:
        (N,) int64 stamps (ns), sorted, duplicates removed; empty for a header-only file.

    Raises:
        FewshotError: no such file, not a CSV, no ``stamp_ns`` column, an empty, non-integer,
            negative or out-of-range stamp (the message names the row).
    """
    path = Path(path)
    if not path.is_file():
        raise FewshotError(path, "no such file")
    try:
        # Read as text: a float parse would round 19-digit nanosecond stamps silently.
        table = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise FewshotError(path, "empty file: expected a 'stamp_ns' column") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"not a readable CSV: {exc}") from None
    table.columns = [str(c).strip() for c in table.columns]
    if "stamp_ns" not in table.columns:
        raise FewshotError(path, "no 'stamp_ns' column")
    text = table["stamp_ns"].str.strip()
    digits = text.str.fullmatch(r"[0-9]+")
    if not digits.all():
        row = int(np.flatnonzero(~digits.to_numpy())[0])
        value = text.iloc[row]
        what = "negative" if value.startswith("-") and value[1:].isdigit() else "not an integer"
        raise FewshotError(path, f"row {row + 2}: stamp_ns {value!r} is {what} (int64 ns)")
    # Python ints: exact for any length, so an out-of-range stamp is caught, not wrapped.
    values = [int(v) for v in text]
    if values and max(values) > _INT64_MAX:
        row = int(np.argmax(np.array([v > _INT64_MAX for v in values])))
        raise FewshotError(path, f"row {row + 2}: stamp_ns {text.iloc[row]} exceeds int64")
    return np.unique(np.array(values, dtype=np.int64))


def write_events(path: str | os.PathLike[str], stamps: np.ndarray) -> None:
    """Write an events CSV (``stamp_ns`` column, sorted, unique) atomically.

    Args:
        path: the file (``events/<name>.csv`` of a log).
        stamps: (N,) integer stamps (ns), >= 0.

    Raises:
        ValueError: a negative or non-integer stamp (a writer's bug, not user input).
    """
    stamps = np.asarray(stamps)
    if stamps.size and (stamps.dtype.kind not in "iu" or stamps.min() < 0):
        raise ValueError("event stamps must be non-negative integers (ns)")
    values = np.unique(stamps.astype(np.int64))
    text = "stamp_ns\n" + "".join(f"{int(v)}\n" for v in values)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
