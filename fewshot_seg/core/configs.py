"""Finding and reading the YAML configs (ontologies, remaps, models, training, ...).

Configs are named either by a path to a YAML file or by a bare name looked up in the config
folder's ``<kind>/`` sub-folder, so ``load_ontology("offroad6")`` and
``load_ontology("my/own.yaml")`` both work. A user adds a dataset by adding YAML, not code.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import yaml

from fewshot_seg.core.errors import FewshotError

# This module lives in fewshot_seg/core/; the package folder is one level up.
_PACKAGE = Path(__file__).resolve().parents[1]


def config_root() -> Path:
    """The folder holding ``ontologies/``, ``remaps/``, ``models/``, ...

    ``$FEWSHOT_CONFIG_DIR`` wins; then the configs shipped inside an installed wheel; then the
    repository's top-level ``configs/`` (an editable checkout).
    """
    env = os.environ.get("FEWSHOT_CONFIG_DIR")
    if env:
        return Path(env)
    shipped = _PACKAGE / "_configs"
    if shipped.is_dir():
        return shipped
    return _PACKAGE.parent / "configs"


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """Read a YAML file with the safe loader; any problem is a :class:`FewshotError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise FewshotError(path, f"malformed YAML{where}: {problem}") from None


def read_yaml_mapping(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise FewshotError(path, "expected a YAML mapping at the top level")
    return data


def resolve_config(kind: str, name_or_path: str | os.PathLike[str]) -> Path:
    """Path of a config given by file path or by name within ``config_root()/kind``."""
    candidate = Path(name_or_path)
    if candidate.suffix in {".yaml", ".yml"} or candidate.exists():
        if not candidate.is_file():
            raise FewshotError(candidate, "no such file")
        return candidate
    folder = config_root() / kind
    for suffix in (".yaml", ".yml"):
        path = folder / f"{name_or_path}{suffix}"
        if path.is_file():
            return path
    known = sorted(p.stem for p in folder.glob("*.y*ml"))
    raise FewshotError(
        folder / f"{name_or_path}.yaml", f"no such {kind} config (known: {', '.join(known)})"
    )


def list_configs(kind: str) -> list[str]:
    """Names of the configs of one kind, e.g. ``list_configs("remaps")``."""
    return sorted(p.stem for p in (config_root() / kind).glob("*.y*ml"))


# ----------------------------------------------------------------------------- dataclasses


def converter(function) -> dict[str, Any]:
    """Field metadata: :func:`build_config` passes the YAML value through ``function``."""
    return {"conv": function}


def probability(value: Any) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError("expected a probability in [0, 1]")
    return value


def non_negative(value: Any) -> float:
    value = float(value)
    if value < 0:
        raise ValueError("expected a number >= 0")
    return value


def build_config(cls: type, data: dict[str, Any], where: str, prefix: str = "") -> Any:
    """A config dataclass ``cls`` from a YAML mapping: keys left out keep their defaults.

    A field whose default factory is a dataclass is a nested section (a mapping); a field
    with ``converter(f)`` metadata has its value checked and converted by ``f``, which raises
    ``ValueError`` or ``TypeError`` for a bad value.

    Raises:
        FewshotError: unknown keys, a section that is not a mapping, a bad value (naming the
            dotted key, at ``where``).
    """
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        keys = ", ".join(prefix + k for k in unknown)
        raise FewshotError(where, f"unknown config keys: {keys}")
    values: dict[str, Any] = {}
    for name, spec in names.items():
        if name not in data:
            continue
        value = data[name]
        factory = spec.default_factory
        if factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory):
            if not isinstance(value, dict):
                raise FewshotError(where, f"{prefix}{name} must be a mapping")
            values[name] = build_config(factory, value, where, f"{prefix}{name}.")
        elif "conv" in spec.metadata:
            try:
                values[name] = spec.metadata["conv"](value)
            except (TypeError, ValueError) as exc:
                raise FewshotError(where, f"{prefix}{name}: {exc} (got {value!r})") from None
        else:
            values[name] = value
    return cls(**values)
