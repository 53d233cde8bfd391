"""Training configs: ``configs/train/*.yaml`` + ``--set key=value`` overrides -> TrainConfig.

Resolution order: built-in defaults, then the YAML file, then the model config it names
(``model: segmenter_tiny`` is replaced by the mapping of ``configs/models/segmenter_tiny.yaml``),
then each ``--set dotted.key=value`` (values parsed as YAML: ``--set optimizer.lr=0.01``,
``--set augment.crop=null``, ``--set model.pretrained=weights/vit.npz``). The result is checked
by the schema below (:mod:`fewshot_seg.core.schema`), written to the run folder as
``config.yaml`` and is itself a valid config. See docs/training.md.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import (
    Float,
    Int,
    Schema,
    SizePair,
    apply_overrides,
    parse_override,
    validate,
)
from fewshot_seg.model.segmenter import SegmenterConfig
from fewshot_seg.train.loss import Normalisation

_NonNegative = Annotated[Float, pydantic.Field(ge=0)]
_Positive = Annotated[Float, pydantic.Field(gt=0)]
_Probability = Annotated[Float, pydantic.Field(ge=0, le=1)]
_PositiveInt = Annotated[Int, pydantic.Field(ge=1)]


def _range(value: Any) -> Any:
    items = list(value) if isinstance(value, list | tuple) else [value]
    if len(items) != 2 or not all(isinstance(v, int | float) for v in items):
        raise ValueError("expected [low, high] with 0 < low <= high")
    if not 0 < items[0] <= items[1]:
        raise ValueError("expected [low, high] with 0 < low <= high")
    return (float(items[0]), float(items[1]))


def _class_weights(value: Any) -> Any:
    """``median_frequency``, ``none``, a list of weights or ``{class: weight}`` (all >= 0)."""

    def weight(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and v >= 0

    if value in ("median_frequency", "none"):
        return value
    if isinstance(value, list) and all(weight(v) for v in value):
        return [float(v) for v in value]
    if isinstance(value, dict) and all(weight(v) for v in value.values()):
        return {str(k): float(v) for k, v in value.items()}
    raise ValueError("expected median_frequency, none, a list of weights or {class: weight}")


def _workers(value: Any) -> Any:
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError("expected auto or a number of DataLoader workers >= 0")
    return value


class OptimizerConfig(Schema):
    """SGD with momentum (the paper's appendix)."""

    lr: _NonNegative = 0.001
    momentum: _NonNegative = 0.9
    weight_decay: _NonNegative = 0.0
    # mmengine's OptimWrapper(clip_grad=dict(max_norm=...)): the gradients' global L2 norm
    # is clipped to this before each step; None = off (the paper's appendix).
    clip_grad_norm: _Positive | None = None


class ScheduleConfig(Schema):
    """Mmengine's PolyLR per iteration: (lr - min_lr) * (1 - it / (total - 1)) ** power + min_lr.

    The first iteration runs at ``lr``, the last at ``min_lr`` (``train.schedule.poly_lr``).
    """

    power: _NonNegative = 0.9
    min_lr: _NonNegative = 1e-5


class PhotometricConfig(Schema):
    """mmseg's ``PhotoMetricDistortion`` (``fewshot_seg.train.photometric``); its defaults.

    Each of brightness (a shift of up to ``brightness_delta`` grey levels), contrast and
    saturation (scales drawn from their ranges) and hue (a rotation of up to ``hue_delta``
    OpenCV hue units, 2 degrees each) is applied to an image with probability 1/2.
    """

    brightness_delta: Annotated[Int, pydantic.Field(ge=0, le=255)] = 32
    contrast_range: Annotated[tuple[float, float], pydantic.BeforeValidator(_range)] = (0.5, 1.5)
    saturation_range: Annotated[tuple[float, float], pydantic.BeforeValidator(_range)] = (
        0.5,
        1.5,
    )
    hue_delta: Annotated[Int, pydantic.Field(ge=0, le=90)] = 18


class AugmentConfig(Schema):
    """Random resize, crop, flip and photometric distortion; sizes (width, height) in pixels.

    ``photometric``: mmseg's ``PhotoMetricDistortion`` after the crop and flip, None = off
    (the paper's appendix lists none); ``{}`` gives mmseg's defaults.
    """

    scale: SizePair = (1440, 900)
    ratio_range: Annotated[tuple[float, float], pydantic.BeforeValidator(_range)] = (0.5, 2.0)
    crop: SizePair = (512, 512)
    crop_prob: _Probability = 0.5
    flip_prob: _Probability = 0.5
    # mmseg's RandomCrop cat_max_ratio: re-draw a crop (up to 10 times) while one class holds
    # more than this share of its labelled pixels; 1.0 = off (the paper's appendix).
    cat_max_ratio: Annotated[Float, pydantic.Field(gt=0, le=1)] = 1.0
    photometric: PhotometricConfig | None = None


class SamplingConfig(Schema):
    """Which training images an epoch draws (``fewshot_seg.train.sampling``).

    ``uniform``: every image once per epoch, shuffled (the paper's appendix).
    ``sequential``: every image once per epoch in the composition's order (mmseg's sampler
    with ``shuffle=False``: fixed batches, e.g. to compare with another trainer).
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

    mode: Literal["uniform", "sequential", "rare_class"] = "uniform"
    temperature: _Positive = 0.01
    in_biome_share: Annotated[Float, pydantic.Field(gt=0, lt=1)] | None = None


class LossConfig(Schema):
    """Class-weighted cross-entropy over labelled pixels (``fewshot_seg.train.loss``).

    ``normalise_by``: what the weighted sum is divided by: ``class_weights`` (the sum of the
    labelled pixels' weights: torch's weighted mean and mmseg >= 1.2's ``avg_non_ignore``),
    ``labelled_pixels`` (their number: mmseg <= 1.1's) or ``all_pixels`` (mmseg's default
    ``avg_non_ignore=False``, unlabelled pixels included). ``lovasz_weight``: the multiple of
    the Lovász-softmax loss added to it (0 = none; mmseg's ``LovaszLoss`` beside the
    ``CrossEntropyLoss``).
    """

    class_weights: Annotated[
        Literal["median_frequency", "none"] | list[float] | dict[str, float],
        pydantic.BeforeValidator(_class_weights),
    ] = "median_frequency"
    normalise_by: Normalisation = "class_weights"
    lovasz_weight: _NonNegative = 0.0


class ValidationConfig(Schema):
    """Validation mIoU with the paper's confidence rule.

    ``interval``: validate after every ``interval``-th epoch and after the last one
    (mmengine's ``val_interval``, counted in epochs); the best checkpoint is chosen among the
    validated epochs.
    """

    threshold: _Probability = 0.5
    scale: SizePair = None
    interval: _PositiveInt = 1


class TrainConfig(Schema):
    """A resolved training config (see ``configs/train/paper.yaml`` for the meaning).

    ``model`` is the model section as a mapping: :class:`SegmenterConfig`'s keys except
    ``n_cls`` (the dataset's ontology gives it), plus ``pretrained`` (false, true or a
    weights file). It is checked against :class:`SegmenterConfig` when the config is.

    ``load_from``: a whole model checkpoint (any layout ``fewshot_seg.model.load_model``
    reads: this project's, the original release's, mmseg's) the run starts from, encoder
    and decoder (mmseg's ``load_from``); it must have the model section's architecture and
    the ontology's class count. ``model.pretrained`` is then not loaded.
    """

    model: dict[str, Any]
    epochs: _PositiveInt = 110
    batch_size: _PositiveInt = 16
    accumulate: _PositiveInt = 1
    optimizer: OptimizerConfig = OptimizerConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    augment: AugmentConfig = AugmentConfig()
    sampling: SamplingConfig = SamplingConfig()
    loss: LossConfig = LossConfig()
    validation: ValidationConfig = ValidationConfig()
    in_biome_val_fraction: _Probability = 0.2
    workers: Annotated[int | Literal["auto"], pydantic.BeforeValidator(_workers)] = "auto"
    cache_mb: Annotated[Int, pydantic.Field(ge=0)] = 1024
    seed: Int = 0
    load_from: str | None = None
    device: str = "auto"
    amp: bool | Literal["auto"] = "auto"

    @pydantic.field_validator("model")
    @classmethod
    def _check_model(cls, value: dict[str, Any], info: pydantic.ValidationInfo) -> dict[str, Any]:
        """The model section is a valid :class:`SegmenterConfig` (n_cls comes later).

        A ``pretrained`` path is made absolute and, when the context says
        ``check_files=True``, must exist.
        """
        context = info.context or {}
        where = context.get("where", "train config")
        pretrained = value.get("pretrained", False)
        if not isinstance(pretrained, bool | str) and pretrained is not None:
            raise FewshotError(where, "model.pretrained must be true, false or a path")
        _segmenter_config(value, 1, where, context)
        return _resolve_pretrained(value, check_files=context.get("check_files", False))

    @pydantic.field_validator("load_from")
    @classmethod
    def _check_load_from(cls, value: str | None, info: pydantic.ValidationInfo) -> str | None:
        """A ``load_from`` path made absolute; with ``check_files`` it must exist."""
        if value is None:
            return None
        path = Path(value)
        if (info.context or {}).get("check_files", False) and not path.exists():
            raise FewshotError(path, "no such checkpoint (load_from)")
        return str(path.resolve())

    @property
    def pretrained(self) -> bool | str:
        """``model.pretrained``: false, true (timm's weights) or a weights file."""
        return self.model.get("pretrained", False)

    def segmenter_config(self, n_cls: int, where: str = "model") -> SegmenterConfig:
        """The model's :class:`SegmenterConfig` for ``n_cls`` classes."""
        return _segmenter_config(self.model, n_cls, where)

    def to_dict(self) -> dict[str, Any]:
        """YAML-ready mapping (tuples as lists)."""
        return self.model_dump(mode="json")


def _segmenter_config(
    model: dict[str, Any], n_cls: int, where: str, context: dict[str, Any] | None = None
) -> SegmenterConfig:
    values = {k: v for k, v in model.items() if k != "pretrained"}
    return validate(
        SegmenterConfig,
        {**values, "n_cls": n_cls},
        where,
        prefix="model",
        kind="model",
        context=context,
    )


def _model_mapping(value: Any, where: str) -> Any:
    """``model: segmenter_tiny`` -> the mapping of ``configs/models/segmenter_tiny.yaml``."""
    if isinstance(value, str):
        return read_yaml_mapping(resolve_config("models", value))
    if isinstance(value, dict):
        return value
    raise FewshotError(where, "'model' must name a model config or be a mapping")


def _resolve_pretrained(model: dict[str, Any], *, check_files: bool) -> dict[str, Any]:
    """A ``model.pretrained`` path made absolute (as users type it: from the working folder)."""
    pretrained = model.get("pretrained", False)
    if not isinstance(pretrained, str):
        return model
    candidate = Path(pretrained)
    if check_files and not candidate.is_file():
        raise FewshotError(candidate, "no such pretrained weights file (model.pretrained)")
    return {**model, "pretrained": str(candidate.resolve())}


def load_train_config(
    name_or_path: str | os.PathLike[str],
    overrides: list[str] | tuple[str, ...] = (),
    *,
    check_files: bool = True,
) -> TrainConfig:
    """Resolve a training config by name (``configs/train/<name>.yaml``) or path.

    Args:
        name_or_path: the config.
        overrides: ``dotted.key=value`` strings (``--set``), applied in order before
            validation; ``model=NAME`` swaps in another model config.
        check_files: check that a ``model.pretrained`` path exists (not needed on resume).

    Raises:
        FewshotError: missing / malformed YAML, unknown keys, bad values (naming the key
            path and the file).
    """
    path = resolve_config("train", name_or_path)
    where = str(path)
    data = read_yaml_mapping(path)
    if "model" not in data:
        raise FewshotError(where, "missing 'model' (a name in configs/models or a mapping)")
    data["model"] = _model_mapping(data["model"], where)
    # ``--set model=NAME`` swaps the whole model section first; ``model.KEY=...`` then
    # changes the section in use, whatever the order on the command line.
    swaps = [text for text in overrides if parse_override(text)[0] == ["model"]]
    for text in swaps:
        data = apply_overrides(data, [text])
        data["model"] = _model_mapping(data["model"], "--set")
    rest = [text for text in overrides if text not in swaps]
    context = {"check_files": check_files}
    return validate(TrainConfig, data, where, overrides=rest, context=context)
