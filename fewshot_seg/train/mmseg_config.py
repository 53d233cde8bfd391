"""An mmsegmentation ``.py`` config read as data: parsed, never executed, ``_base_`` merged.

Top-level ``name = <expression>`` assignments whose values are literals, ``dict(...)``,
lists, tuples, names assigned before in the same file and arithmetic on numbers; ``_base_``
files are read the same way and merged as mmengine merges them (a child's dict updates its
base's key by key, ``_delete_=True`` replaces it). :class:`SectionReader` reads one section's
options, refusing by name what ``fewshot train`` cannot do. Used by ``fewshot train
--from-mmseg`` (:mod:`fewshot_seg.train.from_mmseg` and its sections).
"""

from __future__ import annotations

import ast
import operator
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


def pair_wh(value: Any, where: Path, name: str) -> list[int]:
    """An mmseg (height, width) size as this project's [width, height]."""
    if isinstance(value, int):
        return [value, value]
    if isinstance(value, list | tuple) and len(value) == 2:
        return [int(value[1]), int(value[0])]
    raise FewshotError(where, f"{name}={value!r} is not a size")


class SectionReader:
    """Reads options off one section, refusing by name what ``fewshot train`` cannot do."""

    def __init__(self, where: Path, section: str, values: Any) -> None:
        if isinstance(values, _Unreadable):
            raise FewshotError(where, f"{section} is not a plain value ({values})")
        self.where, self.section = where, section
        self.values = dict(values or {})

    def get(self, key: str, default: Any = None) -> Any:
        """The section's ``key`` (``default`` when absent); an expression is refused."""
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
        """The error that names ``option`` of this section and ``why`` it is not supported."""
        return FewshotError(
            self.where, f"{self.section}.{option} is not supported by fewshot train ({why})"
        )


def is_url(value: Any) -> bool:
    """A ``pretrained`` / ``checkpoint`` value that names a download, not a file."""
    return isinstance(value, str) and re.match(r"^[a-z]+://", value) is not None
