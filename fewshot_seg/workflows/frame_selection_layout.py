"""Where the frame-selection experiment keeps each stage's output in its folder.

``picks/seed{S}/{strategy}_b{budget}/selection.csv`` (a ranked strategy's picks),
``zero_shot/runs/zero_shot_n0_seed{S}``, and ``few_shot/seed{S}/runs/...`` (one run per cell,
named by the frames the strategy actually picked). Read by the experiment
(:mod:`fewshot_seg.workflows.frame_selection`) and by its report
(:mod:`fewshot_seg.workflows.frame_selection_report`).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd


def run_dir(out: Path, *, strategy: str, budget: int, seed: int) -> Path:
    """The training run folder of one cell."""
    if strategy == "random":
        return out / "few_shot" / f"seed{seed}" / "runs" / f"random_n{budget}_seed{seed}"
    shots = picked_count(out, strategy=strategy, budget=budget, seed=seed)
    return out / "few_shot" / f"seed{seed}" / "runs" / f"{strategy}_b{budget}_n{shots}_seed{seed}"


def zero_shot_dir(out: Path, seed: int) -> Path:
    """The zero-shot run folder of ``seed``."""
    return out / "zero_shot" / "runs" / f"zero_shot_n0_seed{seed}"


def selection_csv(out: Path, *, strategy: str, budget: int, seed: int) -> Path:
    """The ``selection.csv`` of a ranked strategy's picks at ``budget`` for ``seed``."""
    return out / "picks" / f"seed{seed}" / f"{strategy}_b{budget}" / "selection.csv"


def picked_count(out: Path, *, strategy: str, budget: int, seed: int) -> int:
    """Frames actually picked (``fewshot select`` picks fewer when the gap leaves no more)."""
    return len(pd.read_csv(selection_csv(out, strategy=strategy, budget=budget, seed=seed)))
