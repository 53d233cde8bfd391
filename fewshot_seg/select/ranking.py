"""Scoring and picking: a combined score, temporal de-duplication and k-center diversity.

Greedy selection: each pick is the eligible frame with the highest
``score + diversity * d / d_max``, where ``d`` is the embedding distance to the nearest frame
picked so far (greedy k-center) and ``d_max`` the largest such distance among the eligible
frames. A pick makes every frame within ``min_gap_s`` of it ineligible, so no two picks are
closer in time than the gap; the diversity term keeps the batch from being fifty views of
the same puddle taken on different days.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch

from fewshot_seg.configs import read_yaml_mapping, resolve_config
from fewshot_seg.errors import FewshotError

#: The signals in the order of the selection table's columns.
SIGNALS = ("reverse", "intervention", "uncertainty", "entropy", "rarity", "novelty")
#: Signals already in [0, 1] with 0 meaning "nothing happened"; the others are scaled within
#: the drive (:func:`scale_within_drive`).
EVENT_SIGNALS = ("reverse", "intervention")


@dataclass(frozen=True)
class SelectConfig:
    """``configs/select/default.yaml`` (see it for the meaning of each key)."""

    weights: dict[str, float] = field(
        default_factory=lambda: {
            "reverse": 2.0,
            "intervention": 2.0,
            "uncertainty": 0.5,
            "entropy": 0.25,
            "rarity": 0.5,
            "novelty": 1.0,
        }
    )
    diversity: float = 0.5
    duplicate_distance: float = 0.05
    reverse_window_s: float = 3.0
    intervention_window_s: float = 3.0
    reverse_speed_mps: float = -0.2
    reverse_min_duration_s: float = 0.5
    rarity_classes: tuple[str, ...] = ("obstacle", "water")
    threshold: float = 0.5
    epsilon_px: float = 2.0
    min_area_px: float = 64.0

    def to_dict(self) -> dict[str, Any]:
        """The YAML form (as the config file is laid out)."""
        return {
            "weights": dict(self.weights),
            "diversity": self.diversity,
            "duplicate_distance": self.duplicate_distance,
            "windows": {
                "reverse_s": self.reverse_window_s,
                "intervention_s": self.intervention_window_s,
            },
            "reverse": {
                "speed_mps": self.reverse_speed_mps,
                "min_duration_s": self.reverse_min_duration_s,
            },
            "rarity_classes": list(self.rarity_classes),
            "threshold": self.threshold,
            "preannotation": {"epsilon_px": self.epsilon_px, "min_area_px": self.min_area_px},
        }


def _number(data: dict, key: str, where: str, low: float = 0.0, high: float = np.inf) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise FewshotError(where, f"{key} must be a number in [{low}, {high}], got {value!r}")
    return float(value)


def _section(data: dict, key: str, known: set[str], where: str) -> dict:
    section = data.get(key, {})
    if not isinstance(section, dict):
        raise FewshotError(where, f"'{key}' must be a mapping")
    unknown = sorted(set(section) - known)
    if unknown:
        raise FewshotError(where, f"unknown keys in '{key}': {', '.join(unknown)}")
    return section


def load_select_config(name_or_path: str | os.PathLike[str] = "default") -> SelectConfig:
    """Read a selection config (``configs/select/<name>.yaml`` or a path); keys left out keep
    the defaults.

    Raises:
        FewshotError: bad YAML, unknown keys or signals, out-of-range numbers.
    """
    path = resolve_config("select", str(name_or_path))
    where = str(path)
    data = read_yaml_mapping(path)
    known = {"weights", "diversity", "duplicate_distance", "windows", "reverse"}
    known |= {"rarity_classes", "threshold"}
    unknown = sorted(set(data) - known - {"preannotation"})
    if unknown:
        raise FewshotError(where, f"unknown keys: {', '.join(unknown)}")
    base = SelectConfig()
    values: dict[str, Any] = {}
    weights = dict(base.weights)
    given = _section(data, "weights", set(SIGNALS), where)
    for key in given:
        weights[key] = _number(given, key, where)
    values["weights"] = weights
    if "diversity" in data:
        values["diversity"] = _number(data, "diversity", where)
    if "duplicate_distance" in data:
        values["duplicate_distance"] = _number(data, "duplicate_distance", where)
    windows = _section(data, "windows", {"reverse_s", "intervention_s"}, where)
    if "reverse_s" in windows:
        values["reverse_window_s"] = _number(windows, "reverse_s", where)
    if "intervention_s" in windows:
        values["intervention_window_s"] = _number(windows, "intervention_s", where)
    reverse = _section(data, "reverse", {"speed_mps", "min_duration_s"}, where)
    if "speed_mps" in reverse:
        values["reverse_speed_mps"] = _number(reverse, "speed_mps", where, -np.inf, 0.0)
    if "min_duration_s" in reverse:
        values["reverse_min_duration_s"] = _number(reverse, "min_duration_s", where)
    if "rarity_classes" in data:
        classes = data["rarity_classes"]
        if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
            raise FewshotError(where, "rarity_classes must be a list of class names")
        values["rarity_classes"] = tuple(classes)
    if "threshold" in data:
        values["threshold"] = _number(data, "threshold", where, 0.0, 1.0)
    pre = _section(data, "preannotation", {"epsilon_px", "min_area_px"}, where)
    if "epsilon_px" in pre:
        values["epsilon_px"] = _number(pre, "epsilon_px", where)
    if "min_area_px" in pre:
        values["min_area_px"] = _number(pre, "min_area_px", where)
    return SelectConfig(**values)


def scale_within_drive(values: np.ndarray) -> np.ndarray:
    """(F,) signal -> [0, 1]: 0 at the drive's median or below, 1 at its 99th percentile.

    NaN (a signal not measured) scales to 0. A signal with no spread scales to 0 everywhere.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    out = np.zeros(len(values), np.float32)
    if not finite.any():
        return out
    low, high = np.percentile(values[finite], [50, 99])
    if high - low <= 1e-9:
        return out
    out[finite] = np.clip((values[finite] - low) / (high - low), 0.0, 1.0)
    return out


def combined_score(
    signals: pd.DataFrame, weights: dict[str, float]
) -> tuple[np.ndarray, list[str]]:
    """The combined score of each frame and the signal that contributes most to it.

    Args:
        signals: one row per frame, a column per name of :data:`SIGNALS` (NaN: unmeasured).
        weights: weight per signal (missing: 0).

    Returns:
        (F,) float64 scores and the name of the leading signal per frame ("" for score 0).
    """
    parts = []
    for name in SIGNALS:
        raw = signals[name].to_numpy(np.float64)
        scaled = np.nan_to_num(raw, nan=0.0) if name in EVENT_SIGNALS else scale_within_drive(raw)
        parts.append(weights.get(name, 0.0) * scaled)
    stacked = np.stack(parts, axis=1)  # (F, S)
    score = stacked.sum(axis=1)
    leader = stacked.argmax(axis=1)
    reasons = [SIGNALS[j] if s > 0 else "" for j, s in zip(leader, score, strict=True)]
    return score, reasons


def pick(
    score: np.ndarray,
    embeddings: np.ndarray,
    stamps: np.ndarray | None,
    budget: int,
    min_gap_s: float,
    diversity: float,
    duplicate_distance: float = 0.0,
) -> list[int]:
    """Greedy picks: best score plus k-center diversity, at least ``min_gap_s`` apart and
    more than ``duplicate_distance`` apart in embedding space.

    Args:
        score: (F,) combined scores.
        embeddings: (F, D) image embeddings.
        stamps: (F,) int64 ns, or None when frames have no time (no de-duplication).
        budget: the most frames to pick.
        min_gap_s: seconds that must separate two picks.
        diversity: weight of the normalised distance to the nearest earlier pick.
        duplicate_distance: frames at most this far from a pick, in units of the drive's
            spread (median distance of the embeddings to their mean), are duplicates of it
            and not picked (0: only exact duplicates).

    Returns:
        frame indices in pick order (fewer than ``budget`` when the gap leaves no more).
    """
    count = len(score)
    eligible = np.ones(count, bool)
    nearest = np.full(count, np.inf, dtype=np.float64)
    e = torch.as_tensor(np.asarray(embeddings, dtype=np.float32))
    spread = float(torch.linalg.norm(e - e.mean(dim=0), dim=1).median()) if count else 0.0
    duplicate = duplicate_distance * spread
    score = np.asarray(score, dtype=np.float64)
    picks: list[int] = []
    while len(picks) < budget and eligible.any():
        if picks and diversity > 0:
            spread = nearest[eligible].max()
            term = nearest / spread if spread > 0 else np.zeros(count)
            gain = score + diversity * term
        else:
            gain = score.copy()
        gain[~eligible] = -np.inf
        best = int(np.argmax(gain))
        picks.append(best)
        eligible[best] = False
        if stamps is not None and min_gap_s > 0:
            close = np.abs(stamps - stamps[best]) < int(round(min_gap_s * 1e9))
            eligible &= ~close
        distance = torch.linalg.norm(e - e[best], dim=1).numpy().astype(np.float64)
        np.minimum(nearest, distance, out=nearest)
        eligible &= nearest > duplicate
    return picks
