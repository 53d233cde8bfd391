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

import ast
import operator
import os
import re
from pathlib import Path
from typing import Any

from fewshot_seg.core.errors import FewshotError

_OPERATORS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Pow: operator.pow,
}


class _Unreadable(ValueError):
    """An expression that is not a plain value (a call, an attribute, a comprehension)."""


def _value(node: ast.AST, names: dict[str, Any]) -> Any:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if node.args or any(k.arg is None for k in node.keywords):
            raise _Unreadable("dict(**...)")
        return {k.arg: _value(k.value, names) for k in node.keywords}
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise _Unreadable("{**...}")
        return {
            _value(k, names): _value(v, names)
            for k, v in zip(node.keys, node.values, strict=True)
            if k is not None
        }
    if isinstance(node, ast.List | ast.Tuple):
        items = [_value(e, names) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Name):
        if node.id in names:
            return names[node.id]
        if node.id in ("True", "False", "None"):
            return {"True": True, "False": False, "None": None}[node.id]
        raise _Unreadable(f"the name {node.id}")
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_value(node.operand, names)
    if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
        return _OPERATORS[type(node.op)](_value(node.left, names), _value(node.right, names))
    if isinstance(node, ast.Constant):
        return node.value
    raise _Unreadable(ast.unparse(node)[:60])


def _merge(base: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """Mmengine's merge: dicts key by key, ``_delete_=True`` replaces, other values replace."""
    out = dict(base)
    for key, value in child.items():
        if isinstance(value, dict) and not value.get("_delete_", False):
            below = out.get(key)
            out[key] = _merge(below, value) if isinstance(below, dict) else dict(value)
        elif isinstance(value, dict):
            out[key] = {k: v for k, v in value.items() if k != "_delete_"}
        else:
            out[key] = value
    return out


def read_mmseg_config(path: Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The merged top-level values of an mmseg ``.py`` config and its ``_base_`` files.

    A value that cannot be read without running code is kept as :class:`_Unreadable`, so
    that only an option that is used is refused.

    Raises:
        FewshotError: a missing or unparsable file, a ``_base_`` that is not a list of
            relative paths, a new-style (``read_base``) config, an inheritance cycle.
    """
    if path in _seen:
        raise FewshotError(path, "_base_ inherits from itself")
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except OSError as exc:
        raise FewshotError(path, f"cannot read the mmseg config: {exc.strerror}") from None
    except SyntaxError as exc:
        raise FewshotError(path, f"not Python syntax: {exc.msg} (line {exc.lineno})") from None
    names: dict[str, Any] = {}
    for statement in tree.body:
        if isinstance(statement, ast.With | ast.ImportFrom | ast.Import):
            raise FewshotError(
                path,
                "a new-style config (imports, read_base) is not read: give its dump "
                "(Config.fromfile(...).dump('flat.py'))",
            )
        if not isinstance(statement, ast.Assign):
            continue
        for target in statement.targets:
            if isinstance(target, ast.Name):
                try:
                    names[target.id] = _value(statement.value, names)
                except (_Unreadable, TypeError, ZeroDivisionError) as exc:
                    names[target.id] = _Unreadable(str(exc))
    base = names.pop("_base_", [])
    bases = [base] if isinstance(base, str) else base
    if not isinstance(bases, list | tuple) or not all(isinstance(b, str) for b in bases):
        raise FewshotError(path, "_base_ must be a path or a list of paths")
    merged: dict[str, Any] = {}
    for name in bases:
        if "::" in name or name.startswith("{{"):
            raise FewshotError(path, f"_base_ {name!r}: only paths relative to the file are read")
        merged = _merge(merged, read_mmseg_config((path.parent / name).resolve(), (*_seen, path)))
    return _merge(merged, names)


def _pair_wh(value: Any, where: Path, name: str) -> list[int]:
    """An mmseg (height, width) size as this project's [width, height]."""
    if isinstance(value, int):
        return [value, value]
    if isinstance(value, list | tuple) and len(value) == 2:
        return [int(value[1]), int(value[0])]
    raise FewshotError(where, f"{name}={value!r} is not a size")


class _Reader:
    """Reads options off one section, refusing by name what ``fewshot train`` cannot do."""

    def __init__(self, where: Path, section: str, values: Any) -> None:
        if isinstance(values, _Unreadable):
            raise FewshotError(where, f"{section} is not a plain value ({values})")
        self.where, self.section = where, section
        self.values = dict(values or {})

    def get(self, key: str, default: Any = None) -> Any:
        value = self.values.get(key, default)
        if isinstance(value, _Unreadable):
            raise FewshotError(self.where, f"{self.section}.{key} is not a plain value ({value})")
        return value

    def only(self, key: str, *allowed: Any, default: Any = None) -> Any:
        """The value, which must be one of ``allowed`` (what this project reproduces)."""
        value = self.get(key, default)
        if value not in allowed:
            shown = ", ".join(repr(a) for a in allowed)
            raise self.refuse(f"{key}={value!r}", f"only {shown}")
        return value

    def refuse(self, option: str, why: str) -> FewshotError:
        return FewshotError(
            self.where, f"{self.section}.{option} is not supported by fewshot train ({why})"
        )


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
    from fewshot_seg.train.from_mmseg_sections import (
        data_sections,
        loss_section,
        model_section,
        optimiser_sections,
    )

    where = Path(path)
    cfg = read_mmseg_config(where.resolve())
    notes = [f"made by fewshot train --from-mmseg {where}"]
    try:
        out: dict[str, Any] = {"model": model_section(cfg, where, notes)}
        out["loss"] = loss_section(cfg, where, notes)
        out.update(optimiser_sections(cfg, where, epochs, notes))
        out.update(data_sections(cfg, where, notes))
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        # A value of another type than mmseg's (a string for a number, a list for a dict).
        raise FewshotError(where, f"an option is not what mmseg takes there: {exc}") from None
    if out["epochs"] is None:
        out.pop("epochs")
    load_from = cfg.get("load_from")
    if isinstance(load_from, str):
        out["load_from"] = load_from  # as mmengine reads it: from the working folder
    randomness = _Reader(where, "randomness", cfg.get("randomness"))
    if randomness.get("seed") is not None:
        out["seed"] = int(randomness.get("seed"))
    for key in ("custom_hooks",):
        if cfg.get(key):
            raise FewshotError(where, f"{key} is not supported by fewshot train (EMA, ...)")
    scaling = _Reader(where, "auto_scale_lr", cfg.get("auto_scale_lr"))
    if scaling.get("enable", False):
        raise scaling.refuse("enable=True", "the lr is not scaled by the batch")
    return out, notes


def is_url(value: Any) -> bool:
    """A ``pretrained`` / ``checkpoint`` value that names a download, not a file."""
    return isinstance(value, str) and re.match(r"^[a-z]+://", value) is not None


def mmseg_train_config(
    path: str | os.PathLike[str],
    overrides: list[str] | tuple[str, ...] = (),
    epochs: int | None = None,
):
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
