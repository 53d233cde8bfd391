"""The config of the label-efficiency experiment (``kind: frame_selection`` in
``configs/experiments/``, run by :mod:`fewshot_seg.workflows.frame_selection`).

Keys left out take the demo's values (:mod:`fewshot_seg.workflows.demo`: ``OUT_OF_BIOME``,
``NEW_BIOME``, ``DemoOptions`` sizes and epochs) and ``configs/train/demo_cpu.yaml``, so the
experiment follows the demo's recipe as it is retuned. Strategies: ``select``, ``random``,
``uncertainty`` and the ablation ``select-no-<signal>`` for each signal of
:data:`fewshot_seg.select.ranking.SIGNALS`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.labels.sparsify import SparsifyOptions

if TYPE_CHECKING:
    from fewshot_seg.workflows.demo import DemoOptions

KIND = "frame_selection"
#: Strategies ranked from the zero-shot model's view of the drive (``random`` is not).
BASE_STRATEGIES = ("select", "random", "uncertainty")
ABLATION_PREFIX = "select-no-"
_KEYS = {
    "name",
    "kind",
    "description",
    "caption",
    "train",
    "set",
    "world",
    "zero_shot_epochs",
    "finetune_epochs",
    "strategies",
    "budgets",
    "ablation_budgets",
    "seeds",
    "select",
    "sparsify",
    "eval",
    "threads",
    "hazard_map",
}
_WORLD_KEYS = {"out_of_biome", "new_biome", "images", "size", "seed", "drive"}
_DRIVE_KEYS = {"rate_hz", "azimuth_steps", "camera_pitch_deg"}


@dataclass(frozen=True)
class SelectionExperiment:
    """A resolved ``kind: frame_selection`` experiment config (see the shipped YAML)."""

    name: str
    path: Path
    train: str
    overrides: tuple[str, ...]
    out_of_biome: tuple[str, ...]
    new_biome: str
    images: int
    size: tuple[int, int]
    world_seed: int
    drive: dict[str, float]
    zero_shot_epochs: int
    finetune_epochs: int
    strategies: tuple[str, ...]
    budgets: tuple[int, ...]
    ablation_budgets: tuple[int, ...]
    seeds: tuple[int, ...]
    select_config: str
    min_gap_s: float
    sparsify: SparsifyOptions
    eval: dict[str, Any]
    threads: int
    hazard_map: bool
    document: dict[str, Any] = field(default_factory=dict)

    def cells(self) -> list[tuple[str, int, int]]:
        """Every few-shot run as (strategy, budget, seed): strategies at every budget, the
        ablation at ``ablation_budgets``.
        """
        from fewshot_seg.select.ranking import SIGNALS

        ablation = [f"{ABLATION_PREFIX}{s}" for s in SIGNALS]
        rows = [(s, b) for s in self.strategies for b in self.budgets]
        rows += [(s, b) for s in ablation for b in self.ablation_budgets]
        return [(s, b, seed) for seed in self.seeds for s, b in rows]


def is_selection_experiment(name_or_path: str | os.PathLike[str]) -> bool:
    """Whether an experiment YAML (name or path) is ``kind: frame_selection``."""
    try:
        path = resolve_config("experiments", name_or_path)
    except FewshotError:
        return False
    return read_yaml_mapping(path).get("kind") == KIND


def _positive_ints(value: Any, where: str, key: str, minimum: int = 1) -> tuple[int, ...]:
    values = value if isinstance(value, list) else [value]
    if not values or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        raise FewshotError(where, f"{key} must be a list of integers")
    if min(values) < minimum or len(set(values)) != len(values):
        raise FewshotError(where, f"{key} must be distinct integers >= {minimum}")
    return tuple(values)


def _biomes(value: Any, default: tuple[str, ...], where: str, key: str) -> tuple[str, ...]:
    """Biome names; ``demo`` (or nothing) = the demo's (``fewshot_seg.workflows.demo``)."""
    from fewshot_seg.synth.biomes import get_biome

    if value in (None, "demo"):
        return default
    names = value if isinstance(value, list) else [value]
    try:
        return tuple(get_biome(str(n)).name for n in names)
    except FewshotError as exc:
        raise FewshotError(where, f"world.{key}: {exc.message}") from None


def _demo_drive(demo: DemoOptions) -> dict[str, float]:
    """The demo's drive settings, the defaults of ``world.drive``.

    They come from :meth:`~fewshot_seg.workflows.demo.DemoOptions.drive_options`.
    """
    log = demo.drive_options()
    return {k: getattr(log, k) for k in sorted(_DRIVE_KEYS)}


def load_selection_experiment(name_or_path: str | os.PathLike[str]) -> SelectionExperiment:
    """Read and validate a ``kind: frame_selection`` experiment YAML.

    Keys left out take the demo's values (``fewshot_seg.workflows.demo``: biomes, ``DemoOptions``
    sizes and epochs, ``configs/train/demo_cpu.yaml``), so the experiment follows the demo's
    recipe.

    Raises:
        FewshotError: unknown keys, bad strategies, budgets, seeds or sizes, a training
            config or select config that does not resolve.
    """
    from fewshot_seg.select.ranking import SIGNALS, load_select_config
    from fewshot_seg.train import load_train_config
    from fewshot_seg.workflows.demo import NEW_BIOME, OUT_OF_BIOME, DemoOptions

    path = resolve_config("experiments", name_or_path)
    data = read_yaml_mapping(path)
    where = str(path)
    if data.get("kind") != KIND:
        raise FewshotError(where, f"not a {KIND} experiment (kind: {data.get('kind')!r})")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise FewshotError(where, f"unknown experiment keys: {', '.join(unknown)}")
    world = data.get("world") or {}
    drive = world.get("drive") or {}
    if not isinstance(world, dict) or set(world) - _WORLD_KEYS:
        raise FewshotError(where, f"world must be a mapping of {', '.join(sorted(_WORLD_KEYS))}")
    if not isinstance(drive, dict) or set(drive) - _DRIVE_KEYS:
        raise FewshotError(where, f"world.drive: keys are {', '.join(sorted(_DRIVE_KEYS))}")
    demo = DemoOptions()
    out_of_biome = _biomes(world.get("out_of_biome"), OUT_OF_BIOME, where, "out_of_biome")
    new_biome = _biomes(world.get("new_biome"), (NEW_BIOME,), where, "new_biome")[0]
    if new_biome in out_of_biome:
        raise FewshotError(where, f"world.new_biome {new_biome} is also an out-of-biome biome")
    size = world.get("size", list(demo.size))
    if not (
        isinstance(size, list) and len(size) == 2 and min(_positive_ints(size, where, "size", 16))
    ):
        raise FewshotError(where, "world.size must be [width, height], each >= 16")
    strategies = tuple(str(s) for s in data.get("strategies", list(BASE_STRATEGIES)))
    known = (*BASE_STRATEGIES, *(f"{ABLATION_PREFIX}{s}" for s in SIGNALS))
    bad = [s for s in strategies if s not in known]
    if bad or not strategies:
        raise FewshotError(
            where, f"strategies: {', '.join(bad) or 'empty'} (known: {', '.join(known)})"
        )
    select = data.get("select") or {}
    sparsify = data.get("sparsify") or {}
    try:
        rules = SparsifyOptions(**{**sparsify, "workers": 1})
        rules.check()
    except (TypeError, FewshotError) as exc:
        raise FewshotError(where, f"sparsify: {exc}") from None
    overrides = tuple(str(v) for v in data.get("set") or [])
    if any(o.split("=", 1)[0].strip() in ("seed", "epochs") for o in overrides):
        raise FewshotError(where, "set: seed is given by 'seeds', epochs by '*_epochs'")
    train = str(data.get("train", "demo_cpu"))
    load_train_config(train, list(overrides))  # fails early, naming the bad key
    experiment = SelectionExperiment(
        name=str(data.get("name") or path.stem),
        path=path,
        train=train,
        overrides=overrides,
        out_of_biome=out_of_biome,
        new_biome=new_biome,
        images=_positive_ints(world.get("images", demo.images), where, "world.images")[0],
        size=(int(size[0]), int(size[1])),
        world_seed=_positive_ints(world.get("seed", demo.seed), where, "world.seed", 0)[0],
        drive={k: float(v) for k, v in {**_demo_drive(demo), **drive}.items()},
        zero_shot_epochs=_positive_ints(
            data.get("zero_shot_epochs", demo.epochs), where, "zero_shot_epochs"
        )[0],
        finetune_epochs=_positive_ints(
            data.get("finetune_epochs", demo.finetune_epochs), where, "finetune_epochs"
        )[0],
        strategies=strategies,
        budgets=_positive_ints(data.get("budgets", [5, 10, 25]), where, "budgets"),
        ablation_budgets=_positive_ints(
            data.get("ablation_budgets") or [], where, "ablation_budgets"
        )
        if data.get("ablation_budgets")
        else (),
        seeds=_positive_ints(data.get("seeds", [0, 1, 2]), where, "seeds", 0),
        select_config=str(select.get("config", "default")),
        min_gap_s=float(select.get("min_gap_s", 2.0)),
        sparsify=rules,
        eval={"threshold": 0.5, "samples": 0, **(data.get("eval") or {})},
        threads=int(data.get("threads", 0)),
        hazard_map=bool(data.get("hazard_map", True)),
        document=data,
    )
    load_select_config(experiment.select_config)
    return experiment


def strategy_config(strategy: str, base):
    """The select config of a strategy: ``select`` the base, ``uncertainty`` that signal
    alone (weight 1, no diversity term), ``select-no-<signal>`` the base with that weight 0.
    """
    from fewshot_seg.select.ranking import SIGNALS

    if strategy == "uncertainty":
        weights = {s: (1.0 if s == "uncertainty" else 0.0) for s in SIGNALS}
        return dataclasses.replace(base, weights=weights, diversity=0.0)
    if strategy.startswith(ABLATION_PREFIX):
        signal = strategy[len(ABLATION_PREFIX) :]
        return dataclasses.replace(base, weights={**base.weights, signal: 0.0})
    return base
