"""Finding and reading the YAML configs (ontologies, remaps, models, training, ...).

Configs are named either by a path to a YAML file or by a bare name looked up in the config
folder's ``<kind>/`` sub-folder, so ``load_ontology("offroad6")`` and
``load_ontology("my/own.yaml")`` both work. A user adds a dataset by adding YAML, not code.
What a config may hold is checked by its schema (:mod:`fewshot_seg.core.schema`).
"""

from __future__ import annotations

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


def names_a_file(name_or_path: str | os.PathLike[str]) -> bool:
    """Whether a config reference is a path (``.yaml`` / ``.yml``, or with a folder in it).

    Anything else is a name, looked up in ``configs/<kind>/``.
    """
    candidate = Path(name_or_path)
    return candidate.suffix in {".yaml", ".yml"} or len(candidate.parts) > 1


def resolve_beside(name_or_path: str | os.PathLike[str], anchor: str | os.PathLike[str]) -> str:
    """A config reference made in the file ``anchor``, looked up beside that file first.

    A relative path (a ``.yaml`` / ``.yml`` name or one with a folder in it) that names a
    file in ``anchor``'s folder becomes that file's path; anything else (a name of
    ``configs/<kind>/``, an absolute path, a path that is not there) is returned as it is,
    to be resolved by :func:`resolve_config` from the working folder.
    """
    text = os.fspath(name_or_path)
    candidate = Path(text)
    if not anchor or not names_a_file(text) or candidate.is_absolute():
        return text
    beside = Path(anchor).parent / candidate
    return str(beside) if beside.is_file() else text


def list_configs(kind: str) -> list[str]:
    """Names of the configs of one kind, e.g. ``list_configs("remaps")``."""
    return sorted(p.stem for p in (config_root() / kind).glob("*.y*ml"))
