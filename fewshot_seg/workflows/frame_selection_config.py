"""The config of the label-efficiency experiment: its schema and loading.

A ``kind: frame_selection`` YAML in ``configs/experiments/``, run by
:mod:`fewshot_seg.workflows.frame_selection`.

Keys left out take the demo's values (:mod:`fewshot_seg.workflows.demo`: ``OUT_OF_BIOME``,
``NEW_BIOME``, ``DemoOptions`` sizes and epochs) and ``configs/train/demo_cpu.yaml``, so the
experiment follows the demo's recipe as it is retuned. Strategies: ``select``, ``random``,
``uncertainty`` and the ablation ``select-no-<signal>`` for each signal of
:data:`fewshot_seg.select.ranking.SIGNALS`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import pydantic

from fewshot_seg.core.configs import names_a_file, read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Float, Int, Schema, apply_overrides, null_as, validate
from fewshot_seg.labels.sparsify import SparsifyOptions
from fewshot_seg.workflows.experiment_config import EvalSection

if TYPE_CHECKING:
    from fewshot_seg.select.ranking import SelectConfig
    from fewshot_seg.workflows.demo import DemoOptions

KIND = "frame_selection"
#: Strategies ranked from the zero-shot model's view of the drive (``random`` is not).
BASE_STRATEGIES = ("select", "random", "uncertainty")
ABLATION_PREFIX = "select-no-"


def _distinct_ints(minimum: int, what: str, *, empty: bool = False) -> pydantic.BeforeValidator:
    """One integer or a list of distinct integers >= ``minimum`` (none at all if ``empty``)."""

    def check(value: Any) -> Any:
        values = value if isinstance(value, list) else [value]
        if empty and not values:
            return values
        if not values or not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise ValueError(f"{what} must be a list of integers")
        if min(values) < minimum or len(set(values)) != len(values):
            raise ValueError(f"{what} must be distinct integers >= {minimum}")
        return values

    return pydantic.BeforeValidator(check)


def _size(value: Any) -> Any:
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 16 for v in value)
    ):
        raise ValueError("world.size must be [width, height], each >= 16")
    return value


_Count = Annotated[Int, pydantic.Field(ge=1)]


class DriveSection(Schema):
    """``world.drive``: the three drives' settings (``fewshot synth log``); None: the demo's."""

    rate_hz: Annotated[Float, pydantic.Field(gt=0)] | None = None
    azimuth_steps: _Count | None = None
    camera_pitch_deg: Float | None = None


class WorldSection(Schema):
    """``world:``: the synthetic world; a key left out (or ``demo``) takes the demo's value."""

    out_of_biome: str | list[str] | None = None
    new_biome: str | list[str] | None = None
    images: _Count | None = None
    size: Annotated[list[int], pydantic.BeforeValidator(_size)] | None = None
    seed: Annotated[Int, pydantic.Field(ge=0)] | None = None
    drive: DriveSection = DriveSection()


class SelectSection(Schema):
    """``select:``: the scoring config of the ``select`` strategies and the gap of picks."""

    config: str = "default"
    min_gap_s: Annotated[Float, pydantic.Field(ge=0)] = 2.0


class StrategySpec(Schema):
    """A named selection variant in ``strategies:``: a select config and ``--set`` overrides.

    ``{name: kcenter, set: [method=kcenter]}`` is ``fewshot select --set method=kcenter`` on the
    experiment's select config; ``config`` names another one (``configs/select/<name>.yaml``).
    """

    name: str
    config: str | None = None
    set: list[str] = []

    @pydantic.field_validator("name")
    @classmethod
    def _not_a_base_name(cls, value: str) -> str:
        if value in BASE_STRATEGIES or value.startswith(ABLATION_PREFIX) or not value:
            raise ValueError(f"strategy name {value!r} is taken by a built-in strategy")
        return value


#: One entry of ``strategies:``: a built-in name, or a mapping (checked as a variant only,
#: so that its own error is the one reported).
_Strategy = Annotated[
    Annotated[str, pydantic.Tag("name")] | Annotated[StrategySpec, pydantic.Tag("variant")],
    pydantic.Discriminator(lambda value: "name" if isinstance(value, str) else "variant"),
]


class SelectionExperimentSchema(Schema):
    """A ``kind: frame_selection`` experiment YAML (see the shipped ``select_vs_random``)."""

    name: str | None = None
    kind: Literal["frame_selection"]
    description: str = ""
    caption: str = ""
    train: str = "demo_cpu"
    set: list[str] = []
    world: WorldSection = WorldSection()
    zero_shot_epochs: _Count | None = None
    finetune_epochs: _Count | None = None
    strategies: list[_Strategy] = list(BASE_STRATEGIES)
    budgets: Annotated[list[int], _distinct_ints(1, "budgets")] = [5, 10, 25]
    ablation_budgets: Annotated[list[int], _distinct_ints(1, "ablation_budgets", empty=True)] = []
    seeds: Annotated[list[int], _distinct_ints(0, "seeds")] = [0, 1, 2]
    select: SelectSection = SelectSection()
    sparsify: dict[str, Any] = {}
    eval: EvalSection = EvalSection(samples=0)
    threads: Annotated[Int, pydantic.Field(ge=0)] = 0
    jobs: Annotated[Int, pydantic.Field(ge=0)] = 0
    hazard_map: bool = True

    _null_is_no_list = null_as(list, "set", "ablation_budgets")

    _null_is_no_section = null_as(dict, "world", "select", "sparsify", "eval")

    @pydantic.field_validator("set")
    @classmethod
    def _no_seed_or_epochs(cls, value: list[str]) -> list[str]:
        if any(o.split("=", 1)[0].strip() in ("seed", "epochs") for o in value):
            raise ValueError("seed is given by 'seeds', epochs by '*_epochs'")
        return value

    @pydantic.field_validator("strategies")
    @classmethod
    def _known_strategies(cls, value: list[str | StrategySpec]) -> list[str | StrategySpec]:
        from fewshot_seg.select.ranking import SIGNALS

        known = (*BASE_STRATEGIES, *(f"{ABLATION_PREFIX}{s}" for s in SIGNALS))
        bad = [s for s in value if isinstance(s, str) and s not in known]
        if bad or not value:
            raise ValueError(
                f"{', '.join(bad) or 'empty'} (known: {', '.join(known)}, or a mapping "
                "{name, config, set} naming a select config)"
            )
        names = [s if isinstance(s, str) else s.name for s in value]
        if len(set(names)) != len(names):
            raise ValueError("strategy names must be distinct")
        return value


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
    jobs: int
    hazard_map: bool
    document: dict[str, Any] = field(default_factory=dict)
    variants: dict[str, tuple[str, tuple[str, ...]]] = field(default_factory=dict)
    """Named variants: strategy name -> (select config, ``--set`` overrides)."""

    def cells(self) -> list[tuple[str, int, int]]:
        """Every few-shot run as (strategy, budget, seed).

        The strategies run at every budget, the ablation at ``ablation_budgets``.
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


def _biomes(value: Any, default: tuple[str, ...], where: str, key: str) -> tuple[str, ...]:
    """Biome names; ``demo`` (or nothing) = the demo's (``fewshot_seg.workflows.demo``)."""
    from fewshot_seg.synth.biomes import get_biome

    if value in (None, "demo"):
        return default
    names = value if isinstance(value, list) else [value]
    files = [str(n) for n in names if names_a_file(str(n))]
    if files:
        # The world's pieces are folders named after their biome (datasets/<name>), and the
        # runs find them again by name: only the shipped biomes have one name everywhere.
        raise FewshotError(
            where,
            f"world.{key}: {files[0]}: a biome file; name a biome of configs/biomes/ "
            "(add the file there, or point $FEWSHOT_CONFIG_DIR at a copy of configs/ "
            "holding it)",
        )
    try:
        return tuple(get_biome(str(n)).name for n in names)
    except FewshotError as exc:
        raise FewshotError(where, f"world.{key}: {exc.message}") from None


def _demo_drive(demo: DemoOptions) -> dict[str, float]:
    """The demo's drive settings, the defaults of ``world.drive``.

    They come from :meth:`~fewshot_seg.workflows.demo.DemoOptions.drive_options`.
    """
    log = demo.drive_options()
    return {k: getattr(log, k) for k in sorted(DriveSection.model_fields)}


def load_selection_experiment(
    name_or_path: str | os.PathLike[str], overrides: Sequence[str] = ()
) -> SelectionExperiment:
    """Read and validate a ``kind: frame_selection`` experiment YAML.

    Keys left out take the demo's values (``fewshot_seg.workflows.demo``: biomes, ``DemoOptions``
    sizes and epochs, ``configs/train/demo_cpu.yaml``), so the experiment follows the demo's
    recipe.

    Args:
        name_or_path: the config.
        overrides: ``KEY.PATH=VALUE`` texts (``--set``) applied to the YAML before it is
            checked; :attr:`SelectionExperiment.document` includes them.

    Raises:
        FewshotError: unknown keys, bad strategies, budgets, seeds or sizes, a training
            config or select config that does not resolve.
    """
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.train import load_train_config
    from fewshot_seg.workflows.demo import NEW_BIOME, OUT_OF_BIOME, DemoOptions

    path = resolve_config("experiments", name_or_path)
    raw = read_yaml_mapping(path)
    where = str(path)
    if raw.get("kind") != KIND:
        raise FewshotError(where, f"not a {KIND} experiment (kind: {raw.get('kind')!r})")
    schema = validate(SelectionExperimentSchema, raw, where, kind="experiment", overrides=overrides)
    world, demo = schema.world, DemoOptions()
    out_of_biome = _biomes(world.out_of_biome, OUT_OF_BIOME, where, "out_of_biome")
    new_biome = _biomes(world.new_biome, (NEW_BIOME,), where, "new_biome")[0]
    if new_biome in out_of_biome:
        raise FewshotError(where, f"world.new_biome {new_biome} is also an out-of-biome biome")
    try:
        rules = SparsifyOptions(**{**schema.sparsify, "workers": 1})
        rules.check()
    except (TypeError, FewshotError) as exc:
        raise FewshotError(where, f"sparsify: {exc}") from None
    load_train_config(schema.train, schema.set)  # fails early, naming the bad key
    size = world.size or list(demo.size)
    drive = {k: v for k, v in world.drive.model_dump().items() if v is not None}
    experiment = SelectionExperiment(
        name=schema.name or path.stem,
        path=path,
        train=schema.train,
        overrides=tuple(schema.set),
        out_of_biome=out_of_biome,
        new_biome=new_biome,
        images=world.images or demo.images,
        size=(size[0], size[1]),
        world_seed=demo.seed if world.seed is None else world.seed,
        drive={k: float(v) for k, v in {**_demo_drive(demo), **drive}.items()},
        zero_shot_epochs=schema.zero_shot_epochs or demo.epochs,
        finetune_epochs=schema.finetune_epochs or demo.finetune_epochs,
        strategies=tuple(s if isinstance(s, str) else s.name for s in schema.strategies),
        budgets=tuple(schema.budgets),
        ablation_budgets=tuple(schema.ablation_budgets),
        seeds=tuple(schema.seeds),
        select_config=schema.select.config,
        min_gap_s=schema.select.min_gap_s,
        sparsify=rules,
        eval={"threshold": 0.5, "samples": 0, **schema.eval.model_dump(exclude_unset=True)},
        threads=schema.threads,
        jobs=schema.jobs,
        hazard_map=schema.hazard_map,
        document=apply_overrides(raw, overrides),  # the file as run, overrides included
        variants={
            s.name: (s.config or schema.select.config, tuple(s.set))
            for s in schema.strategies
            if isinstance(s, StrategySpec)
        },
    )
    load_select_config(experiment.select_config)
    for name, (config, sets) in experiment.variants.items():
        try:
            load_select_config(config, sets)
        except FewshotError as exc:
            raise FewshotError(where, f"strategy {name}: {exc}") from None
    return experiment


def strategy_config(
    strategy: str,
    base: SelectConfig,
    variants: dict[str, tuple[str, tuple[str, ...]]] | None = None,
) -> SelectConfig:
    """The select config of a strategy.

    ``select``: the base; ``uncertainty``: that signal alone (weight 1, no diversity term,
    ranked by score); ``select-no-<signal>``: the base with that weight 0; a named variant
    (``variants``): its select config with its overrides.
    """
    from fewshot_seg.select.ranking import SIGNALS, load_select_config

    if variants and strategy in variants:
        config, sets = variants[strategy]
        return load_select_config(config, sets)
    if strategy == "uncertainty":
        weights = {s: (1.0 if s == "uncertainty" else 0.0) for s in SIGNALS}
        update = {"weights": weights, "diversity": 0.0, "method": "score", "event_picks": False}
        return base.model_copy(update=update)
    if strategy.startswith(ABLATION_PREFIX):
        signal = strategy[len(ABLATION_PREFIX) :]
        return base.model_copy(update={"weights": {**base.weights, signal: 0.0}})
    return base
