"""Training configs: ``configs/train/*.yaml`` + ``--set key=value`` overrides -> TrainConfig.

Resolution order: built-in defaults, then the YAML file, then the model config it names
(``model: segmenter_tiny`` is replaced by the mapping of ``configs/models/segmenter_tiny.yaml``),
then each ``--set dotted.key=value`` (values parsed as YAML: ``--set optimizer.lr=0.01``,
``--set augment.crop=null``, ``--set model.pretrained=weights/vit.npz``). The result is written
to the run folder as ``config.yaml`` and is itself a valid config.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fewshot_seg.core.configs import build_config as _build
from fewshot_seg.core.configs import converter as _conv
from fewshot_seg.core.configs import non_negative as _non_negative
from fewshot_seg.core.configs import probability as _probability
from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.model.segmenter import SegmenterConfig


def _pair(value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    if isinstance(value, int) and not isinstance(value, bool):
        return (value, value)
    items = list(value)
    if len(items) != 2 or not all(isinstance(v, int) and v > 0 for v in items):
        raise ValueError("expected two positive integers")
    return (items[0], items[1])


def _range(value: Any) -> tuple[float, float]:
    items = [float(v) for v in value]
    if len(items) != 2 or not 0 < items[0] <= items[1]:
        raise ValueError("expected [low, high] with 0 < low <= high")
    return (items[0], items[1])


def _positive_int(value: Any) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < 1:
        raise ValueError("expected a positive integer")
    return int(value)


def _ratio(value: Any) -> float:
    value = float(value)
    if not 0.0 < value <= 1.0:
        raise ValueError("expected a share in (0, 1]")
    return value


def _optional_positive(value: Any) -> float | None:
    return None if value is None else _positive_float(value)


def _optional_share(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    if not 0.0 < value < 1.0:
        raise ValueError("expected null or a share in (0, 1)")
    return value


def _positive_float(value: Any) -> float:
    value = float(value)
    if not value > 0:
        raise ValueError("expected a positive number")
    return value


def _choice(*options: str):
    def check(value: Any) -> str:
        if str(value) not in options:
            raise ValueError(f"expected one of {', '.join(options)}")
        return str(value)

    return check


def _class_weights(value: Any) -> Any:
    if isinstance(value, str):
        return _choice("median_frequency", "none")(value)
    if isinstance(value, list) and all(isinstance(v, int | float) and v >= 0 for v in value):
        return [float(v) for v in value]
    if isinstance(value, dict) and all(
        isinstance(v, int | float) and v >= 0 for v in value.values()
    ):
        return {str(k): float(v) for k, v in value.items()}
    raise ValueError("expected median_frequency, none, a list of weights or {class: weight}")


def _workers(value: Any) -> int | str:
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError("expected auto or a number of DataLoader workers >= 0")
    return value


@dataclass
class OptimizerConfig:
    """SGD with momentum (the paper's appendix)."""

    lr: float = field(default=0.001, metadata=_conv(_non_negative))
    momentum: float = field(default=0.9, metadata=_conv(_non_negative))
    weight_decay: float = field(default=0.0, metadata=_conv(_non_negative))
    # mmengine's OptimWrapper(clip_grad=dict(max_norm=...)): the gradients' global L2 norm
    # is clipped to this before each step; None = off (the paper's appendix).
    clip_grad_norm: float | None = field(default=None, metadata=_conv(_optional_positive))


@dataclass
class ScheduleConfig:
    """Polynomial decay per iteration: (lr - min_lr) * (1 - it / total) ** power + min_lr."""

    power: float = field(default=0.9, metadata=_conv(_non_negative))
    min_lr: float = field(default=1e-5, metadata=_conv(_non_negative))


@dataclass
class AugmentConfig:
    """Random resize, crop and flip. Sizes are (width, height) in pixels, as in mmseg."""

    scale: tuple[int, int] | None = field(default=(1440, 900), metadata=_conv(_pair))
    ratio_range: tuple[float, float] = field(default=(0.5, 2.0), metadata=_conv(_range))
    crop: tuple[int, int] | None = field(default=(512, 512), metadata=_conv(_pair))
    crop_prob: float = field(default=0.5, metadata=_conv(_probability))
    flip_prob: float = field(default=0.5, metadata=_conv(_probability))
    # mmseg's RandomCrop cat_max_ratio: re-draw a crop (up to 10 times) while one class holds
    # more than this share of its labelled pixels; 1.0 = off (the paper's appendix).
    cat_max_ratio: float = field(default=1.0, metadata=_conv(_ratio))


@dataclass
class SamplingConfig:
    """Which training images an epoch draws (``fewshot_seg.train.sampling``).

    ``uniform``: every image once per epoch, shuffled (the paper's appendix).
    ``rare_class``: DAFormer's rare-class sampling: each draw first picks a class c with
    probability softmax((1 - f_c) / temperature) over the classes' labelled-pixel shares f_c,
    then an image that holds c; the epoch keeps its length.

    ``in_biome_share``: the share of each epoch's draws that are in-biome samples (the
    few-shot set), drawn again as often as it takes; the rest are out-of-biome samples drawn
    without replacement. None (the paper's appendix) draws every sample once, so 20 in-biome
    samples beside 250 out-of-biome ones are 7 % of what the model sees. It plays the part of
    mmseg's ``RepeatDataset`` around the small set, with the share stated instead of a
    repeat count. Only with ``mode: uniform``.
    """

    mode: str = field(default="uniform", metadata=_conv(_choice("uniform", "rare_class")))
    temperature: float = field(default=0.01, metadata=_conv(_positive_float))
    in_biome_share: float | None = field(default=None, metadata=_conv(_optional_share))


@dataclass
class LossConfig:
    """Class-weighted cross-entropy over labelled pixels."""

    class_weights: Any = field(default="median_frequency", metadata=_conv(_class_weights))


@dataclass
class ValidationConfig:
    """Validation mIoU with the paper's confidence rule, every epoch."""

    threshold: float = field(default=0.5, metadata=_conv(_probability))
    scale: tuple[int, int] | None = field(default=None, metadata=_conv(_pair))


@dataclass
class TrainConfig:
    """A resolved training config (see ``configs/train/paper.yaml`` for the meaning)."""

    model: dict[str, Any]
    epochs: int = field(default=110, metadata=_conv(_positive_int))
    batch_size: int = field(default=16, metadata=_conv(_positive_int))
    accumulate: int = field(default=1, metadata=_conv(_positive_int))
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    in_biome_val_fraction: float = field(default=0.2, metadata=_conv(_probability))
    workers: int | str = field(default="auto", metadata=_conv(_workers))
    cache_mb: int = field(default=1024, metadata=_conv(lambda v: int(_non_negative(v))))
    seed: int = field(default=0, metadata=_conv(int))
    device: str = field(default="auto", metadata=_conv(str))
    amp: str | bool = field(default="auto", metadata=_conv(lambda v: v if v == "auto" else bool(v)))

    @property
    def pretrained(self) -> bool | str:
        return self.model.get("pretrained", False)

    def segmenter_config(self, n_cls: int, where: str = "model") -> SegmenterConfig:
        """The model's :class:`SegmenterConfig` for ``n_cls`` classes."""
        values = {k: v for k, v in self.model.items() if k != "pretrained"}
        values["n_cls"] = n_cls
        return SegmenterConfig.from_dict(values, where)

    def to_dict(self) -> dict[str, Any]:
        """YAML-ready mapping (tuples as lists)."""

        def plain(value: Any) -> Any:
            if isinstance(value, tuple):
                return list(value)
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, list):
                return [plain(v) for v in value]
            return value

        return plain(dataclasses.asdict(self))


def _model_mapping(value: Any, where: str) -> dict[str, Any]:
    if isinstance(value, str):
        path = resolve_config("models", value)
        mapping = read_yaml_mapping(path)
        return mapping
    if isinstance(value, dict):
        return dict(value)
    raise FewshotError(where, "'model' must name a model config or be a mapping")


def _apply_override(data: dict[str, Any], text: str) -> None:
    if "=" not in text:
        raise FewshotError("--set", f"expected key=value, got {text!r}")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if not isinstance(child, dict):
            raise FewshotError("--set", f"unknown config key {'.'.join(parts[: depth + 1])!r}")
        node = child
    last = parts[-1]
    model_keys = {f.name for f in dataclasses.fields(SegmenterConfig)} | {"pretrained"}
    allowed = last in node or (parts[0] == "model" and len(parts) == 2 and last in model_keys)
    if not allowed:
        raise FewshotError("--set", f"unknown config key {key.strip()!r}")
    node[last] = value


def load_train_config(
    name_or_path: str | os.PathLike[str],
    overrides: list[str] | tuple[str, ...] = (),
    check_files: bool = True,
) -> TrainConfig:
    """Resolve a training config by name (``configs/train/<name>.yaml``) or path.

    Args:
        name_or_path: the config.
        overrides: ``dotted.key=value`` strings (``--set``).
        check_files: check that a ``model.pretrained`` path exists (not needed on resume).

    Raises:
        FewshotError: missing / malformed YAML, unknown keys, bad values (naming the key).
    """
    path = resolve_config("train", name_or_path)
    raw = read_yaml_mapping(path)
    where = str(path)
    if "model" not in raw:
        raise FewshotError(where, "missing 'model' (a name in configs/models or a mapping)")
    defaults = TrainConfig(model={}).to_dict()
    merged = copy.deepcopy(defaults)
    for key, value in raw.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and key != "model":
            merged[key].update(value)
        else:
            merged[key] = value
    merged["model"] = _model_mapping(merged["model"], where)
    for text in overrides:
        _apply_override(merged, text)
        if not isinstance(merged["model"], dict):  # --set model=other_model_config
            merged["model"] = _model_mapping(merged["model"], "--set")
    config = _build(TrainConfig, merged, where)
    pretrained = config.model.get("pretrained", False)
    if isinstance(pretrained, str):
        candidate = Path(pretrained)
        if check_files and not candidate.is_file():
            raise FewshotError(candidate, "no such pretrained weights file (model.pretrained)")
        # A relative weights path is taken from the working directory, as users type it.
        config.model["pretrained"] = str(candidate.resolve())
    elif pretrained not in (True, False, None):
        raise FewshotError(where, "model.pretrained must be true, false or a path")
    # Validate the model mapping early (n_cls is filled in from the data later).
    config.segmenter_config(1, where)
    return config
