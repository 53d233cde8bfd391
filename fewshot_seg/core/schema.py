"""Typed config schemas: one pydantic model per config kind, one way to load and override.

Every YAML the project reads as a config (train, model, experiment, select, ontology and
remap, ``log.yaml``, topics) is checked by a :class:`Schema` subclass: unknown keys are
errors, values are converted to their declared types, and a bad value is reported as one
:class:`~fewshot_seg.core.errors.FewshotError` naming the file and the dotted key path, e.g.
``error: configs/train/demo_cpu.yaml: optimizer.lr: Input should be greater than 0 (got -1)``.

Overrides from the command line use mmengine's ``--cfg-options`` / Hydra's syntax,
``--set a.b=c``: the value is parsed as YAML (``--set optimizer.lr=1e-4``,
``--set sampling.in_biome_share=null``, ``--set model.pretrained=false``) and replaces the
key in the mapping before validation, so an override is checked exactly like the file.

Pydantic (not OmegaConf) because the configs are validated data with constraints (ranges,
choices, cross-field rules), and pydantic's errors carry the key path we report.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import pydantic
import yaml

from fewshot_seg.core.errors import FewshotError

__all__ = ["Schema", "apply_overrides", "parse_override", "validate"]

SchemaT = TypeVar("SchemaT", bound=pydantic.BaseModel)


class Schema(pydantic.BaseModel):
    """Base of every config schema: unknown keys are errors; instances are immutable."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, validate_default=True)


def _key_path(location: Sequence[int | str], prefix: str) -> str:
    """``("optimizer", "lr")`` -> ``"optimizer.lr"``; list positions as ``classes[2]``."""
    text = prefix
    for part in location:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text or "(top level)"


def _describe(error: Mapping[str, Any], prefix: str) -> str:
    """One pydantic error as ``key.path: message (got value)``."""
    location = [p for p in error.get("loc", ()) if not str(p).startswith("function-")]
    message = str(error.get("msg", "invalid value"))
    message = message.removeprefix("Value error, ")
    if error.get("type") == "extra_forbidden":
        return f"unknown config key: {_key_path(location, prefix)}"
    if error.get("type") == "missing":
        return f"{_key_path(location, prefix)}: required key is missing"
    got = error.get("input")
    shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
    return f"{_key_path(location, prefix)}: {message}{shown}"


def validate(
    schema: type[SchemaT],
    data: Any,
    where: str | os.PathLike[str],
    *,
    prefix: str = "",
) -> SchemaT:
    """Check a YAML mapping against ``schema`` and return the typed config.

    Args:
        schema: the pydantic model of this config kind.
        data: the parsed YAML (normally a mapping; anything else is an error).
        where: the file (or option) the data came from, named in the error.
        prefix: dotted key path of ``data`` inside a larger file (``"model"`` for the
            ``model:`` section of a train config), prepended to reported key paths.

    Raises:
        FewshotError: at ``where``, naming the first bad key path and what is wrong, with
            a count of further problems when there are several.
    """
    if not isinstance(data, Mapping):
        raise FewshotError(where, f"{prefix or 'config'} must be a mapping")
    try:
        return schema.model_validate(dict(data))
    except pydantic.ValidationError as exc:
        errors = exc.errors()
        first = _describe(errors[0], prefix)
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise FewshotError(where, first + more) from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=c"`` -> (``["a", "b"]``, YAML value of ``c``).

    Raises:
        FewshotError: at ``--set`` when there is no ``=`` or the key is empty.
    """
    key, sep, value = text.partition("=")
    parts = [part.strip() for part in key.split(".")]
    if not sep or not all(parts):
        raise FewshotError("--set", f"expected KEY.PATH=VALUE, got {text!r}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError:
        parsed = value  # not YAML: the literal text (a path with a colon, say)
    return parts, parsed


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A deep copy of ``data`` with each ``KEY.PATH=VALUE`` override set, in order.

    Intermediate sections are created where the file leaves them out (defaults apply to the
    rest); a key path through a value that is not a mapping is an error. Validation happens
    afterwards, so an override is checked like the file (unknown keys included).

    Raises:
        FewshotError: at ``--set``, for a malformed override or a path through a non-mapping.
    """
    result = copy.deepcopy(dict(data))
    for text in overrides:
        parts, value = parse_override(text)
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                where = ".".join(parts[: depth + 1])
                raise FewshotError("--set", f"{text}: {where} is not a mapping")
            node = child
        node[parts[-1]] = value
    return result
