"""``fewshot train --from-mmseg CONFIG.py``: an mmsegmentation config as a training config.

The config is parsed as Python syntax, never executed (like the checkpoint import,
:mod:`fewshot_seg.model.import_mmseg`): top-level ``name = <expression>`` assignments whose
values are literals, ``dict(...)``, lists, tuples, names assigned before in the same file and
arithmetic on numbers; ``_base_`` files are read the same way and merged as mmengine merges
them (a child's dict updates its base's key by key, ``_delete_=True`` replaces it). What it
maps is listed in docs/training.md ("Same as mmseg"); any option that changes training and
that ``fewshot train`` cannot reproduce is refused by name, so that the written config is
the same optimisation or nothing.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.train.from_mmseg_sections import (
    data_sections,
    loss_section,
    model_section,
    optimiser_sections,
)
from fewshot_seg.train.mmseg_config import SectionReader, is_url, read_mmseg_config

if TYPE_CHECKING:
    from fewshot_seg.train.config import TrainConfig


def convert_mmseg_config(
    path: str | os.PathLike[str], epochs: int | None = None
) -> tuple[dict[str, Any], list[str]]:
    """The training-config mapping equivalent to an mmseg config, and notes on it.

    Args:
        path: the mmseg ``.py`` config.
        epochs: the epochs to train: an ``IterBasedTrainLoop``'s ``max_iters`` counts
            iterations, which depend on the data (``--epochs`` gives them).

    Returns:
        ``(mapping, notes)``: a mapping :func:`~fewshot_seg.train.config.load_train_config`
        validates, and lines for the written file's header.

    Raises:
        FewshotError: an option ``fewshot train`` cannot honour, named.
    """
    where = Path(path)
    cfg = read_mmseg_config(where.resolve())
    notes = [f"made by fewshot train --from-mmseg {where}"]
    try:
        out: dict[str, Any] = {"model": model_section(cfg, where, notes)}
        out["loss"] = loss_section(cfg, where, notes)
        out.update(optimiser_sections(cfg, where, epochs=epochs, notes=notes))
        out.update(data_sections(cfg, where, notes))
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        # A value of another type than mmseg's (a string for a number, a list for a dict).
        raise FewshotError(where, f"an option is not what mmseg takes there: {exc}") from None
    if out["epochs"] is None:
        out.pop("epochs")
    load_from = cfg.get("load_from")
    if isinstance(load_from, str):
        out["load_from"] = load_from  # as mmengine reads it: from the working folder
    randomness = SectionReader(where, "randomness", cfg.get("randomness"))
    if randomness.get("seed") is not None:
        out["seed"] = int(randomness.get("seed"))
    for key in ("custom_hooks",):
        if cfg.get(key):
            raise FewshotError(where, f"{key} is not supported by fewshot train (EMA, ...)")
    scaling = SectionReader(where, "auto_scale_lr", cfg.get("auto_scale_lr"))
    if scaling.get("enable", False):
        raise scaling.refuse("enable=True", "the lr is not scaled by the batch")
    return out, notes


def mmseg_train_config(
    path: str | os.PathLike[str],
    overrides: list[str] | tuple[str, ...] = (),
    epochs: int | None = None,
) -> tuple[TrainConfig, list[str]]:
    """The validated :class:`~fewshot_seg.train.config.TrainConfig` of an mmseg config.

    ``overrides`` (``--set``) apply to the converted mapping first, so that one command can
    give what the mmseg config names as a download (``--set model.pretrained=FILE``).

    Returns:
        ``(config, notes)``: the config, and the lines of the written file's header.

    Raises:
        FewshotError: an option it cannot honour, named; a pretrained download not replaced.
    """
    from fewshot_seg.core.schema import apply_overrides, validate
    from fewshot_seg.train.config import TrainConfig

    mapping, notes = convert_mmseg_config(path, epochs)
    pretrained = apply_overrides(mapping, overrides)["model"].get("pretrained")
    if is_url(pretrained):
        raise FewshotError(
            path,
            f"model.pretrained is a download ({pretrained}): fetch it and add "
            "--set model.pretrained=FILE (or =false to train from scratch)",
        )
    config = validate(
        TrainConfig, mapping, str(path), overrides=overrides, context={"check_files": True}
    )
    return config, notes
