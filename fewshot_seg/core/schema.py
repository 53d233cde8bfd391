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
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Annotated, Any, TypeVar

import pydantic
import yaml

from fewshot_seg.core.errors import FewshotError

__all__ = [
    "SCHEMA_CONFIG",
    "Float",
    "Int",
    "Name",
    "Schema",
    "SizePair",
    "apply_overrides",
    "describe_errors",
    "null_as",
    "parse_override",
    "validate",
]

SchemaT = TypeVar("SchemaT")

SCHEMA_CONFIG = pydantic.ConfigDict(
    extra="forbid", frozen=True, validate_default=True, coerce_numbers_to_str=True
)
"""The rules of every schema: unknown keys are errors, instances are immutable, defaults are
checked too, and a YAML number where a name is expected (``name: 2024``) is that text."""


class Schema(pydantic.BaseModel):
    """Base of every config schema: unknown keys are errors; instances are immutable.

    A config class that the code also builds by keyword and copies with
    :func:`dataclasses.replace` (``SegmenterConfig``) is a ``pydantic.dataclasses.dataclass``
    with ``extra="forbid"`` instead; :func:`validate` takes either.
    """

    model_config = SCHEMA_CONFIG


def _not_a_boolean(value: Any) -> Any:
    """YAML's ``yes`` / ``true`` is no number (pydantic's lax mode would read it as 1)."""
    if isinstance(value, bool):
        raise ValueError("expected a number, not a boolean")
    return value


Int = Annotated[int, pydantic.BeforeValidator(_not_a_boolean)]
"""An integer field that refuses booleans (constraints go in a ``Field`` after it)."""

Float = Annotated[float, pydantic.BeforeValidator(_not_a_boolean)]
"""A number field that refuses booleans (constraints go in a ``Field`` after it)."""


def _size_pair(value: Any) -> Any:
    """``512`` -> (512, 512); a list must be two positive integers; null stays null."""
    if value is None:
        return None
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value, value]
    items = list(value) if isinstance(value, list | tuple) else [value]
    if len(items) != 2 or not all(
        isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in items
    ):
        raise ValueError("expected two positive integers")
    return (items[0], items[1])


SizePair = Annotated[tuple[int, int] | None, pydantic.BeforeValidator(_size_pair)]
"""An image size in pixels, ``[width, height]`` (one number for a square), or null."""

Name = Annotated[str, pydantic.StringConstraints(min_length=1)]
"""A name that must not be empty (an ontology, a frame, a topic, a sensor)."""


def null_as(empty: Callable[[], Any], *fields: str) -> Any:
    """A before-validator of ``fields``: YAML null (a key with nothing under it) is ``empty()``.

    ``cameras:`` with no entries under it parses as ``None``; it means no cameras, as if
    the key were left out. Use in a schema's body:
    ``_sections = null_as(dict, "cameras", "events")``.
    """

    def _null_is_empty(cls: type, value: Any) -> Any:
        return empty() if value is None else value

    return pydantic.field_validator(*fields, mode="before")(_null_is_empty)


_ADAPTERS: dict[Any, pydantic.TypeAdapter[Any]] = {}


def _adapter(schema: Any) -> pydantic.TypeAdapter[Any]:
    """Pydantic's validator of a schema class, built once (building one costs milliseconds)."""
    if schema not in _ADAPTERS:
        _ADAPTERS[schema] = pydantic.TypeAdapter(schema)
    return _ADAPTERS[schema]


def _key_path(location: Sequence[int | str], prefix: str) -> str:
    """``("optimizer", "lr")`` -> ``"optimizer.lr"``; list positions as ``classes[2]``."""
    text = prefix
    for part in location:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text or "(top level)"


def _location(error: Mapping[str, Any]) -> list[int | str]:
    """The key path of a pydantic error, without pydantic's tags.

    Pydantic adds the names of union members (``int``, ``literal['auto']``,
    ``tuple[int, int]``) and of validator functions to an error's location.
    """
    return [
        part for part in error.get("loc", ()) if isinstance(part, int) or not _TAG.match(str(part))
    ]


# What pydantic puts in an error's location besides keys: the members of a union.
_TAG = re.compile(
    r"^(function-\w+|literal\[.*\]|(int|float|str|bool|none|list|dict|tuple)(\[.*\])?|"
    r"constrained-\w+|is-instance\[.*\]|lax-or-strict\[.*\]|json-or-python\[.*\])$"
)


def _describe(error: Mapping[str, Any], prefix: str) -> str:
    """One pydantic error as ``key.path: message (got value)``."""
    location = _location(error)
    message = str(error.get("msg", "invalid value"))
    message = message.removeprefix("Value error, ").removeprefix("Assertion failed, ")
    if error.get("type") in _MAPPING_EXPECTED:
        message = "expected a mapping"
    if error.get("type") == "missing":
        return f"{_key_path(location, prefix)}: required key is missing"
    got = error.get("input")
    shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
    if not location and not prefix:  # a rule across keys (a model validator) names its keys
        return message
    return f"{_key_path(location, prefix)}: {message}{shown}"


# Pydantic's "Input should be a valid dictionary or instance of OptimizerConfig": a section
# given as a plain value; the class name means nothing to a user.
_MAPPING_EXPECTED = ("model_type", "dict_type", "dataclass_type", "model_attributes_type")

# A key that is not in a model (extra="forbid"), or not in a pydantic dataclass.
_UNKNOWN_KEY = ("extra_forbidden", "unexpected_keyword_argument")


def describe_errors(
    errors: Sequence[Mapping[str, Any]], *, prefix: str = "", kind: str = "config"
) -> str:
    """Pydantic's errors as one line: the unknown keys together, else the first problem.

    ``unknown config keys: augment.flip, seeed`` (all of them: a misspelt file usually has
    several) or ``optimizer.lr: Input should be greater than 0 (got -1)``, with a count of
    the further problems.
    """
    unknown = [e for e in errors if e.get("type") in _UNKNOWN_KEY]
    # A union reports each member's failure at one key: count keys, not errors.
    paths = list(dict.fromkeys(_key_path(_location(e), prefix) for e in errors))
    if unknown:
        keys = ", ".join(sorted(_key_path(_location(e), prefix) for e in unknown))
        first, rest = f"unknown {kind} keys: {keys}", len(paths) - len(unknown)
    else:
        first, rest = _describe(errors[0], prefix), len(paths) - 1
    return first + (f" (and {rest} more problems)" if rest else "")


def validate(
    schema: type[SchemaT],
    data: Any,
    where: str | os.PathLike[str],
    *,
    prefix: str = "",
    kind: str = "config",
    overrides: Sequence[str] = (),
    context: Mapping[str, Any] | None = None,
) -> SchemaT:
    """Check a YAML mapping against ``schema`` and return the typed config.

    Args:
        schema: the pydantic model (or pydantic dataclass) of this config kind.
        data: the parsed YAML (normally a mapping; anything else is an error).
        where: the file (or option) the data came from, named in the error.
        prefix: dotted key path of ``data`` inside a larger file (``"model"`` for the
            ``model:`` section of a train config), prepended to reported key paths.
        kind: the config kind named in the unknown-keys error (``experiment``, ``model``).
        overrides: ``KEY.PATH=VALUE`` texts (``--set``) applied to ``data`` first
            (:func:`apply_overrides`); an error at a key one of them set names it.
        context: passed to the schema's validators (pydantic's ``info.context``); ``where``
            and ``prefix`` are added, so a validator that checks a nested config can name
            them.

    Raises:
        FewshotError: at ``where``, naming the bad key paths and what is wrong, with a count
            of further problems when there are several.
    """
    if not isinstance(data, Mapping):
        raise FewshotError(where, f"{prefix or kind} must be a mapping")
    data = apply_overrides(data, overrides) if overrides else dict(data)
    # The overrides as (full key path, text), also for a nested validate() that a validator
    # calls with this context (the model section of a train config).
    applied = [(_key_path(parse_override(text)[0], prefix), text) for text in overrides] + list(
        (context or {}).get(_APPLIED, [])
    )
    full_context = {**(context or {}), "where": str(where), "prefix": prefix, _APPLIED: applied}
    try:
        typed: SchemaT = _adapter(schema).validate_python(data, context=full_context)
        return typed
    except pydantic.ValidationError as exc:
        errors = exc.errors()
        message = describe_errors(errors, prefix=prefix, kind=kind)
        culprits = _overrides_at(errors, applied, prefix)
        if culprits:
            message += f" (from --set {', '.join(culprits)})"
        raise FewshotError(where, message) from None


_APPLIED = "_overrides"  # the context key of the overrides applied so far


def _overrides_at(
    errors: Sequence[Mapping[str, Any]], applied: Sequence[tuple[str, str]], prefix: str
) -> list[str]:
    """The overrides that set a key an error is about (or a section holding it).

    A rule across keys (an error at the top level) may fail for any of them.
    """
    paths = {_key_path(_location(e), prefix) for e in errors}
    if _key_path([], "") in paths:
        return [text for _, text in applied]
    return [
        text
        for key, text in applied
        if any(p == key or p.startswith(key + ".") or key.startswith(p + ".") for p in paths)
    ]


_EXPONENT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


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
    if isinstance(parsed, str) and _EXPONENT.match(parsed.strip()):
        parsed = float(parsed)  # YAML 1.1 reads 1e-4 as text; YAML 1.2 and users: a number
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
