"""Choosing the batch: one pick per event window, then the budget's rest by the config's method.

The order of work (``configs/select/default.yaml``, docs/select.md):

1. **Event windows** (``event_picks``): each reverse and each intervention is a window of
   frames before it (``windows``). A window gets at most one pick, the frame closest to its
   event (the view of what made the vehicle back off, or the driver take over); its other
   frames are then not picked. Interventions go first, then reverses, each in time order,
   until the budget is spent. Without ``event_picks`` the events only weigh in the ``score``
   method's combined score, as signals.
2. **The rest of the budget** by ``method`` over the frames still eligible, with the event
   picks as already chosen: ``typiclust``, ``kcenter``, ``stratified``, ``balanced`` (the
   stretches of ``stratified``, each taking its frame of highest class-balanced entropy) or
   ``badge`` (:mod:`fewshot_seg.select.coverage`), or ``score`` (the combined score plus a diversity
   term, :func:`fewshot_seg.select.ranking.pick`).

Every rule keeps picks ``min_gap_s`` apart in time and farther apart than
``duplicate_distance`` in embedding space (the same view seen again when the vehicle backs
out over its own track).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.select import coverage
from fewshot_seg.select.ranking import SelectConfig, pick
from fewshot_seg.select.signals import window_before

#: The reason written for a pick of each method (selection.csv's ``reason``).
METHOD_REASON = {
    "typiclust": "typical",
    "kcenter": "coverage",
    "badge": "gradient",
    "stratified": "stretch",
    "balanced": "balanced-entropy",
}


@dataclass(frozen=True)
class Event:
    """A moment the drive marked: ``kind`` (reverse or intervention) at ``stamp_ns``."""

    kind: str
    stamp_ns: int


@dataclass(frozen=True)
class BatchInputs:
    """What the batch rules read about a drive's frames.

    Attributes:
        score: (F,) float64 combined score (:func:`fewshot_seg.select.ranking.combined_score`).
        embeddings: (F, D) float32 image embeddings (mean encoder patch token).
        gradients: (F, G) float32 gradient embeddings (BADGE), or None when not measured.
        stamps: (F,) int64 ns, or None for frames without time (no gap, no events).
        events: the drive's reverses and interventions.
        balanced: (F,) class-balanced entropy (:func:`fewshot_seg.select.signals.
            balanced_entropy`), or None when not measured.
    """

    score: np.ndarray
    embeddings: np.ndarray
    gradients: np.ndarray | None
    stamps: np.ndarray | None
    events: tuple[Event, ...]
    balanced: np.ndarray | None = None


def _spread(embeddings: np.ndarray) -> float:
    """The drive's spread: median distance of the embeddings to their mean."""
    if not len(embeddings):
        return 0.0
    centre = embeddings.mean(axis=0, keepdims=True)
    return float(np.median(coverage.pairwise_distances(embeddings, centre)))


def event_windows(inputs: BatchInputs, config: SelectConfig) -> list[tuple[str, np.ndarray]]:
    """Each event's window: ``(kind, (F,) float32 closeness)``, 0 outside the window.

    Interventions first, then reverses, each in time order (the order the picks are made).
    """
    if inputs.stamps is None:
        return []
    seconds = {"reverse": config.windows.reverse_s, "intervention": config.windows.intervention_s}
    order = sorted(inputs.events, key=lambda e: (e.kind != "intervention", e.stamp_ns))
    return [
        (e.kind, window_before(inputs.stamps, np.array([e.stamp_ns]), seconds[e.kind]))
        for e in order
    ]


def choose_batch(
    inputs: BatchInputs, *, config: SelectConfig, budget: int, min_gap_s: float
) -> tuple[list[int], list[str]]:
    """The picks and the reason of each, in pick order.

    Args:
        inputs: the frames' scores, embeddings, stamps and events.
        config: ``method``, ``event_picks``, windows, diversity, duplicate distance, seed.
        budget: the most frames to pick.
        min_gap_s: seconds that must separate two picks.

    Returns:
        (frame indices, reasons): fewer than ``budget`` when the gap leaves no more frames.
        A reason is the event's kind, the method's (``typical``, ``coverage``, ``stretch``,
        ``gradient``, ``balanced-entropy``) or, for ``score``, ``""`` (the caller names the
        leading signal).

    Raises:
        ValueError: ``badge`` without gradient embeddings, ``balanced`` without its entropy.
    """
    x = np.asarray(inputs.embeddings, dtype=np.float64)
    count = len(x)
    eligible = np.ones(count, bool)
    duplicate = config.duplicate_distance * _spread(x)
    gap_ns = int(round(min_gap_s * 1e9))

    def exclude(best: int) -> np.ndarray:
        near = coverage.pairwise_distances(x, x[best : best + 1])[:, 0] <= duplicate
        if inputs.stamps is not None and gap_ns > 0:
            near |= np.abs(inputs.stamps - inputs.stamps[best]) < gap_ns
        return near

    picks: list[int] = []
    reasons: list[str] = []
    if config.event_picks:
        for kind, closeness in event_windows(inputs, config):
            if len(picks) >= budget:
                break
            inside = closeness > 0
            candidates = inside & eligible
            if candidates.any():
                best = int(np.argmax(np.where(candidates, closeness, -np.inf)))
                picks.append(best)
                reasons.append(kind)
                eligible[best] = False
                eligible &= ~exclude(best)
            eligible &= ~inside  # one pick per window
    rest = budget - len(picks)
    if rest <= 0 or not eligible.any():
        return picks, reasons
    method = config.method
    if method == "score":
        more = pick(
            inputs.score,
            x,
            inputs.stamps,
            budget=rest,
            min_gap_s=min_gap_s,
            diversity=config.diversity,
            duplicate_distance=config.duplicate_distance,
            chosen=picks,
            eligible=eligible,
        )
        return picks + more, reasons + [""] * len(more)
    if method == "kcenter":
        more = coverage.kcenter_greedy(
            x, rest, centres=x[picks] if picks else None, eligible=eligible, exclude=exclude
        )
    elif method == "stratified":
        more = coverage.stratified(
            x, rest, stamps=inputs.stamps, chosen=picks, eligible=eligible, exclude=exclude
        )
    elif method == "balanced":
        if inputs.balanced is None:
            raise ValueError("method balanced needs the class-balanced entropy")
        more = coverage.stratified(
            x, rest, stamps=inputs.stamps, chosen=picks, eligible=eligible, exclude=exclude,
            value=np.asarray(inputs.balanced, np.float64),
        )  # fmt: skip
    elif method == "typiclust":
        more = coverage.typiclust(
            x, rest, chosen=picks, eligible=eligible, exclude=exclude, seed=config.seed
        )
    else:  # badge
        if inputs.gradients is None:
            raise ValueError("method badge needs gradient embeddings")
        g = np.asarray(inputs.gradients, dtype=np.float64)
        more = coverage.kmeans_plus_plus(
            g, rest, centres=g[picks] if picks else None, eligible=eligible, exclude=exclude,
            seed=config.seed,
        )  # fmt: skip
    return picks + more, reasons + [METHOD_REASON[method]] * len(more)
