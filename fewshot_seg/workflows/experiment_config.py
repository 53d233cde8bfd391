"""The experiment config of ``fewshot experiment``: its schema and its loading.

A YAML of ``configs/experiments/`` becomes an :class:`Experiment`, the grid of runs that
:mod:`fewshot_seg.workflows.experiment` runs.

An experiment YAML::

    name: ycor_cpu
    train: tiny                      # configs/train/<name> or a path
    set: [epochs=30, ...]            # --set overrides for every run (seed is set per run)
    datasets: {ycor_train: data/ycor_train_sparse, ycor_test: data/ycor_test}
    settings:                        # the rows of Table 1, one per setting x shots
      - name: ycor
        out_of_biome: []             # dataset names (their train split)
        in_biome: ycor_train         # N samples drawn from here (80/20 train/val)
        shots: [10, 25, 50]          # 0 = out-of-biome data only
        test: ycor_test
    seeds: [0, 1]
    checkpoint: best                 # best (by in-biome val mIoU, as the paper) or last
    eval: {threshold: 0.5, split: test, mode: whole, scale: [256, 128]}
    caption: "..."

Dataset paths are relative to ``--data-root``. ``fewshot experiment CONFIG --set KEY=VALUE``
changes a key of this file (``--set seeds=[0]``, ``--set eval.threshold=0.4``) before it is
checked; the experiment folder's ``experiment.yaml`` is the config with the overrides, so
rerunning on that folder sees the same values.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import pydantic

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Float, Int, Schema, SizePair, null_as, validate

if TYPE_CHECKING:
    from fewshot_seg.evaluate.evaluate import EvalOptions

_Count = Annotated[Int, pydantic.Field(ge=1)]


class EvalSection(Schema):
    """``eval:``: how each cell's checkpoint is scored (``fewshot eval``'s options)."""

    threshold: Annotated[Float, pydantic.Field(ge=0, le=1)] = 0.5
    split: str = "test"
    mode: Literal["whole", "slide"] = "whole"
    window: _Count = 512
    stride: _Count = 480
    scale: SizePair = None
    batch: _Count = 1
    samples: Annotated[Int, pydantic.Field(ge=0)] = 4
    refine: Literal["none", "guided"] = "none"  # fewshot eval --refine


def _non_empty_ints(minimum: int, what: str) -> pydantic.BeforeValidator:
    """A list of integers >= ``minimum``, with the error saying so (``what`` names it)."""

    def check(value: Any) -> Any:
        ok = isinstance(value, list) and value
        if not ok or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= minimum for v in value
        ):
            raise ValueError(f"{what} must be a non-empty list of integers >= {minimum}")
        return value

    return pydantic.BeforeValidator(check)


class SettingSection(Schema):
    """One entry of ``settings:``: out-of-biome datasets + N in-biome shots, a test set."""

    name: str | None = None
    out_of_biome: list[str] = []
    in_biome: str | None = None
    shots: Annotated[list[int], _non_empty_ints(0, "shots")] = [0]
    test: str

    _none_is_empty = null_as(list, "out_of_biome")


class ExperimentSchema(Schema):
    """An experiment YAML (see the module docstring); cross-key rules in :meth:`_grid`."""

    name: str | None = None
    train: str
    set: list[str] = []
    datasets: dict[str, str]
    settings: list[SettingSection]
    seeds: Annotated[list[int], _non_empty_ints(0, "seeds")]
    checkpoint: Literal["best", "last"] = "best"
    eval: EvalSection = EvalSection()
    caption: str = ""
    description: str = ""

    _none_is_empty = null_as(list, "set", "settings")

    @pydantic.field_validator("set")
    @classmethod
    def _no_seed(cls, value: list[str]) -> list[str]:
        if any(o.split("=", 1)[0].strip() == "seed" for o in value):
            raise ValueError("seed is given per run by 'seeds'")
        return value

    @pydantic.field_validator("datasets")
    @classmethod
    def _some_datasets(cls, value: dict[str, str]) -> dict[str, str]:
        if not value:
            raise ValueError("datasets must map names to dataset folders")
        return value

    @pydantic.model_validator(mode="after")
    def _grid(self) -> ExperimentSchema:
        """Settings name defined datasets, have the data their shots need, unique names."""
        if not self.settings:
            raise ValueError("settings is empty")
        labels = [s.name or f"setting{i}" for i, s in enumerate(self.settings)]
        for label, setting in zip(labels, self.settings, strict=True):
            in_biome = [setting.in_biome] if setting.in_biome else []
            for name in (*setting.out_of_biome, *in_biome, setting.test):
                if name not in self.datasets:
                    known = ", ".join(self.datasets)
                    raise ValueError(f"{label}: dataset {name!r} is not in datasets ({known})")
            if any(s > 0 for s in setting.shots) and not setting.in_biome:
                raise ValueError(f"{label}: shots > 0 need an in_biome dataset")
            if 0 in setting.shots and not setting.out_of_biome:
                raise ValueError(f"{label}: shots 0 needs out_of_biome datasets")
        if len(set(labels)) != len(labels):
            raise ValueError("setting names must be unique")
        return self


@dataclass(frozen=True)
class Setting:
    """One training composition family: out-of-biome datasets + N in-biome shots."""

    name: str
    out_of_biome: tuple[str, ...]
    in_biome: str | None
    shots: tuple[int, ...]
    test: str


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid."""

    setting: Setting
    shots: int
    seed: int

    @property
    def name(self) -> str:
        """The run's folder name, ``<setting>_n<shots>_seed<seed>``."""
        return f"{self.setting.name}_n{self.shots}_seed{self.seed}"


@dataclass
class Experiment:
    """A resolved experiment config: dataset paths under the data root, settings named."""

    name: str
    path: Path
    train: str
    overrides: list[str]
    datasets: dict[str, Path]
    settings: list[Setting]
    seeds: list[int]
    checkpoint: str = "best"
    eval: dict[str, Any] = field(default_factory=dict)
    caption: str = ""
    document: dict[str, Any] = field(default_factory=dict)

    def runs(self) -> Iterator[RunSpec]:
        """The grid in order: setting, then shots, then seed."""
        for setting in self.settings:
            for shots in setting.shots:
                for seed in self.seeds:
                    yield RunSpec(setting, shots, seed)

    def used_datasets(self) -> list[str]:
        """The names of the datasets the settings use, sorted."""
        used = {n for s in self.settings for n in (*s.out_of_biome, s.in_biome, s.test) if n}
        return sorted(used)


def load_experiment(
    name_or_path: str | os.PathLike[str],
    data_root: str | os.PathLike[str] = ".",
    *,
    check_data: bool = True,
    overrides: Sequence[str] = (),
) -> Experiment:
    """Read and validate an experiment YAML (by name in ``configs/experiments`` or path).

    Args:
        name_or_path: the config.
        data_root: the folder its relative dataset paths start from.
        check_data: check that every dataset the settings use is a dataset folder.
        overrides: ``KEY.PATH=VALUE`` texts (``--set``) applied to the YAML before it is
            checked; :attr:`Experiment.document` includes them.

    Raises:
        FewshotError: unknown keys, undefined dataset names, bad shots / seeds, a training
            config that does not resolve, missing dataset folders (with ``check_data``).
    """
    from fewshot_seg.core.schema import apply_overrides
    from fewshot_seg.train import load_train_config

    path = resolve_config("experiments", name_or_path)
    raw = read_yaml_mapping(path)
    schema = validate(ExperimentSchema, raw, path, kind="experiment", overrides=overrides)
    load_train_config(schema.train, schema.set)  # fails early, naming the bad key
    root = Path(data_root)
    experiment = Experiment(
        name=schema.name or path.stem,
        path=path,
        train=schema.train,
        overrides=list(schema.set),
        datasets={name: root / folder for name, folder in schema.datasets.items()},
        settings=[
            Setting(
                s.name or f"setting{i}", tuple(s.out_of_biome), s.in_biome, tuple(s.shots), s.test
            )
            for i, s in enumerate(schema.settings)
        ],
        seeds=list(schema.seeds),
        checkpoint=schema.checkpoint,
        eval=schema.eval.model_dump(mode="json"),
        caption=schema.caption,
        document=apply_overrides(raw, overrides),  # the file as run, overrides included
    )
    eval_options(experiment)  # the inference options' own rules (stride <= window)
    if check_data:
        for name in experiment.used_datasets():
            if not (experiment.datasets[name] / "manifest.csv").is_file():
                raise FewshotError(
                    experiment.datasets[name],
                    f"dataset {name!r} of {path.name} is not a dataset folder",
                )
    return experiment


def eval_options(experiment: Experiment, checkpoint: Path | None = None) -> EvalOptions:
    """The :class:`~fewshot_seg.evaluate.evaluate.EvalOptions` of the ``eval:`` block.

    Without ``eval.scale`` the images are resized to the size ``checkpoint`` was validated at
    (as ``fewshot eval CHECKPOINT`` does; their own size when it records none or no
    checkpoint is given).

    Raises:
        FewshotError: at the experiment file, for options ``fewshot eval`` would refuse.
    """
    from fewshot_seg.evaluate.evaluate import EvalOptions
    from fewshot_seg.evaluate.inference import InferenceOptions, choose_scale
    from fewshot_seg.evaluate.refine import refinement

    section = validate(EvalSection, experiment.eval, experiment.path, prefix="eval")
    scale = section.scale
    if scale is None and checkpoint is not None:
        scale = choose_scale(checkpoint, None).scale
    inference = InferenceOptions(
        mode=section.mode,
        window=section.window,
        stride=section.stride,
        scale=scale,
        batch=section.batch,
        refine=refinement(section.refine),
    )
    try:
        inference.check()
    except FewshotError as exc:
        raise FewshotError(experiment.path, f"eval: {exc.path.lstrip('-')} {exc.message}") from None
    return EvalOptions(
        threshold=section.threshold,
        split=section.split,
        inference=inference,
        samples=section.samples,
        overwrite=True,
    )
