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
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import numpy as np
import pandas as pd
import pydantic
import torch

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.schema import Float, Int, Schema, validate

#: The signals in the order of the selection table's columns.
SIGNALS = ("reverse", "intervention", "uncertainty", "entropy", "rarity", "novelty")
#: Signals already in [0, 1] with 0 meaning "nothing happened"; the others are scaled within
#: the drive (:func:`scale_within_drive`).
EVENT_SIGNALS = ("reverse", "intervention")
#: The weights of ``configs/select/default.yaml`` (a test keeps the two equal).
DEFAULT_WEIGHTS = {
    "reverse": 2.0,
    "intervention": 2.0,
    "uncertainty": 0.5,
    "entropy": 0.25,
    "rarity": 0.5,
    "novelty": 1.0,
}


_Number = Annotated[Float, pydantic.Field(ge=0)]
"""A YAML number (not a boolean) >= 0."""
_Probability = Annotated[Float, pydantic.Field(ge=0, le=1)]


def _weights(value: Any) -> Any:
    """``{signal: weight}``; signals left out keep their default weight."""
    if not isinstance(value, dict):
        raise ValueError(f"expected a mapping of signal -> weight ({', '.join(SIGNALS)})")
    unknown = sorted(set(value) - set(SIGNALS))
    if unknown:
        raise ValueError(f"unknown signals {', '.join(map(str, unknown))}")
    return {**DEFAULT_WEIGHTS, **value}


class Windows(Schema):
    """How long before an event its frames count (s)."""

    reverse_s: _Number = 3.0
    intervention_s: _Number = 3.0


class ReverseRule(Schema):
    """Velocity along the heading below ``speed_mps`` for ``min_duration_s`` is a reverse."""

    speed_mps: Annotated[Float, pydantic.Field(le=0)] = -0.2
    min_duration_s: _Number = 0.5


class Preannotation(Schema):
    """Polygon simplification (pixels) and the smallest region kept (pixels)."""

    epsilon_px: _Number = 2.0
    min_area_px: _Number = 64.0


#: How the batch is chosen after the event picks (:mod:`fewshot_seg.select.coverage`).
METHODS = ("typiclust", "kcenter", "badge", "stratified", "score")


class SelectConfig(Schema):
    """``configs/select/default.yaml``: see it for the meaning of each key.

    The sections of the file are the nested schemas.
    """

    method: Literal["typiclust", "kcenter", "badge", "stratified", "balanced", "score"] = (
        "stratified"
    )
    embedding: Literal["tokens", "layout"] = "tokens"
    event_picks: bool = False
    seed: Annotated[Int, pydantic.Field(ge=0)] = 0
    weights: Annotated[dict[str, _Number], pydantic.BeforeValidator(_weights)] = dict(
        DEFAULT_WEIGHTS
    )
    diversity: _Number = 0.5
    duplicate_distance: _Number = 0.05
    windows: Windows = Windows()
    reverse: ReverseRule = ReverseRule()
    rarity_classes: tuple[str, ...] = ("obstacle", "water")
    threshold: _Probability = 0.5
    preannotation: Preannotation = Preannotation()

    @pydantic.field_validator("rarity_classes", mode="before")
    @classmethod
    def _class_names(cls, value: Any) -> Any:
        if not isinstance(value, list | tuple) or not all(isinstance(c, str) for c in value):
            raise ValueError("expected a list of class names")
        return value

    def to_dict(self) -> dict[str, Any]:
        """The YAML form (as the config file is laid out)."""
        return self.model_dump(mode="json")


def load_select_config(
    name_or_path: str | os.PathLike[str] = "default", overrides: Sequence[str] = ()
) -> SelectConfig:
    """Read a selection config (``configs/select/<name>.yaml`` or a path).

    Keys left out keep the defaults.

    Args:
        name_or_path: the config.
        overrides: ``KEY.PATH=VALUE`` texts (``--set``, e.g. ``weights.novelty=2``),
            applied before validation.

    Raises:
        FewshotError: bad YAML, unknown keys or signals, out-of-range numbers.
    """
    path = resolve_config("select", str(name_or_path))
    return validate(SelectConfig, read_yaml_mapping(path), path, overrides=overrides)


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
    *,
    budget: int,
    min_gap_s: float,
    diversity: float,
    duplicate_distance: float = 0.0,
    chosen: Sequence[int] = (),
    eligible: np.ndarray | None = None,
) -> list[int]:
    """Greedy picks: best score plus k-center diversity.

    Picks are at least ``min_gap_s`` apart and more than ``duplicate_distance`` apart in
    embedding space.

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
        chosen: frames picked before (event picks): they count as earlier picks for the
            diversity term, and frames of their gap or duplicates of them are not picked.
        eligible: (F,) bool, frames that may be picked (default: all).

    Returns:
        frame indices in pick order, ``chosen`` not included (fewer than ``budget`` when the
        gap leaves no more).
    """
    count = len(score)
    eligible = np.ones(count, bool) if eligible is None else np.asarray(eligible, bool).copy()
    nearest = np.full(count, np.inf, dtype=np.float64)
    e = torch.as_tensor(np.asarray(embeddings, dtype=np.float32))
    spread = float(torch.linalg.norm(e - e.mean(dim=0), dim=1).median()) if count else 0.0
    duplicate = duplicate_distance * spread
    score = np.asarray(score, dtype=np.float64)
    picks: list[int] = []

    def taken(best: int) -> None:
        nonlocal eligible
        eligible[best] = False
        if stamps is not None and min_gap_s > 0:
            close = np.abs(stamps - stamps[best]) < int(round(min_gap_s * 1e9))
            eligible &= ~close
        distance = torch.linalg.norm(e - e[best], dim=1).numpy().astype(np.float64)
        np.minimum(nearest, distance, out=nearest)
        eligible &= nearest > duplicate

    for best in chosen:
        taken(int(best))
    while len(picks) < budget and eligible.any():
        if (picks or len(chosen)) and diversity > 0:
            spread = nearest[eligible].max()
            term = nearest / spread if spread > 0 else np.zeros(count)
            gain = score + diversity * term
        else:
            gain = score.copy()
        gain[~eligible] = -np.inf
        best = int(np.argmax(gain))
        picks.append(best)
        taken(best)
    return picks


def why(reason: str, row: pd.Series, config: SelectConfig) -> str:
    """A short human reason for a pick, e.g. ``reverse in 1.2 s`` or ``novelty 0.31``."""
    if reason in ("reverse", "intervention"):
        window = config.windows.reverse_s if reason == "reverse" else config.windows.intervention_s
        # window_before's value is 1 - 0.5 dt / window: invert it for the time to the event.
        dt = 2.0 * (1.0 - row[reason]) * window
        return f"{reason} in {dt:.1f} s" if dt >= 0.05 else f"at the {reason}"
    if reason == "uncertainty":
        return f"{100 * row['uncertainty']:.0f}% below {config.threshold:g}"
    if reason == "entropy":
        return f"entropy {row['entropy']:.2f}"
    if reason == "rarity":
        return f"{100 * row['rarity']:.1f}% {'/'.join(config.rarity_classes)}"
    if reason == "novelty":
        return f"novelty {row['novelty']:.1f}x"
    if reason == "typical":
        return "typical of a part of the drive with no pick"
    if reason == "stretch":
        return "typical of a stretch of the drive with no pick"
    if reason == "coverage":
        return "farthest from the earlier picks"
    if reason == "gradient":
        return "uncertain, unlike the earlier picks"
    if reason == "balanced-entropy":
        return f"most unsure of its stretch on rare classes ({row['balanced_entropy']:.2f})"
    return "diversity"
