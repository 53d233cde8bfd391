"""The architecture's rules (docs/architecture.md), checked on the source tree.

Imports go leftwards in the layer order only, no two modules import each other (directly or
round a longer loop, lazily or for type checking only), no module imports another's private
(``_name``) objects, no module is over 500 lines, no file cites a design document outside the
repository, and the package never imports the test support.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# The order of docs/architecture.md: a module may import only from its own package and the
# packages to its left.
LAYERS = [
    "core",
    "label_tools",
    "formats",
    "labels",
    "model",
    "train",
    "evaluate",
    "mapping",
    "select",
    "synth",
    "workflows",
    "cli",
]
RANK = {name: rank for rank, name in enumerate(LAYERS)}
# The top-level modules of fewshot_seg: the package itself may import only core (its version
# and public names), ``python -m fewshot_seg`` is the CLI.
TOP_LEVEL = {"__init__": "core", "__main__": "cli"}
MAX_LINES = 500
# Folders that are not the repository's own text: tools' state and generated outputs.
NOT_SCANNED = {
    ".git",
    ".venv",
    "runs",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".mypy_cache",
    ".hypothesis",
    "build",
    "dist",
}


def package_modules() -> list[Path]:
    """Every .py file of the library: fewshot_seg/ and label_tools/."""
    return sorted([*(ROOT / "fewshot_seg").rglob("*.py"), *(ROOT / "label_tools").rglob("*.py")])


def module_name(path: Path) -> str:
    """Dotted module name of a file under ROOT (``fewshot_seg.core.metric``)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name of this project; None for anything else.

    Raises:
        AssertionError: a package of fewshot_seg that is not in :data:`LAYERS` (add it to
            the order here and in docs/architecture.md).
    """
    parts = module.split(".")
    if parts[0] == "label_tools":
        return "label_tools"
    if parts[0] != "fewshot_seg":
        return None
    if len(parts) == 1:
        return TOP_LEVEL["__init__"]
    if (ROOT / "fewshot_seg" / parts[1]).is_dir():
        assert parts[1] in RANK, f"fewshot_seg/{parts[1]} is in no layer of docs/architecture.md"
        return parts[1]
    return TOP_LEVEL.get(parts[1], "core")


def imported_modules(path: Path, text: str | None = None) -> list[tuple[int, str]]:
    """(line, absolute dotted name) of every import in a file, lazy and TYPE_CHECKING ones too.

    ``from package import name`` yields ``package.name`` as well as ``package``, since the name
    may be a module. ``text`` stands for the file's contents when given.
    """
    if text is None:
        text = path.read_text(encoding="utf-8")
    tree = ast.parse(text, filename=str(path))
    own = module_name(path).split(".")
    if path.name != "__init__.py":
        own = own[:-1]  # the package a relative import starts from
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = own[: len(own) - (node.level - 1)]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            found += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
    return found


def test_every_package_imports_only_layers_to_its_left() -> None:
    violations = []
    for path in package_modules():
        source = layer_of(module_name(path))
        assert source is not None
        for line, target in imported_modules(path):
            wanted = layer_of(target)
            if wanted is not None and RANK[wanted] > RANK[source]:
                rel = path.relative_to(ROOT)
                violations.append(f"{rel}:{line}: {source} imports {target} ({wanted})")
    assert not violations, "imports to the right of the layer order:\n" + "\n".join(violations)


def import_graph(sources: dict[Path, str]) -> dict[str, set[str]]:
    """Module -> the project's modules it imports (every import: lazy, TYPE_CHECKING too).

    ``sources`` maps each file to its text; only imports of modules among them are edges.
    """
    names = {module_name(path): path for path in sources}
    graph: dict[str, set[str]] = {name: set() for name in names}
    for name, path in names.items():
        found = imported_modules(path, sources[path])
        # ``from package import module`` imports the module, not the package's other names.
        submodules = {(line, t.rsplit(".", 1)[0]) for line, t in found if t in names and "." in t}
        for line, target in found:
            if target in names and target != name and (line, target) not in submodules:
                graph[name].add(target)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of modules that import each other round a loop (strongly connected, > 1)."""
    order: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's algorithm; the graph is a few hundred modules
        order[node] = low[node] = len(order)
        stack.append(node)
        for target in sorted(graph[node]):
            if target not in order:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], order[target])
        if low[node] == order[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                cycles.append(sorted(group))

    for node in sorted(graph):
        if node not in order:
            visit(node)
    return cycles


def private_imports(path: Path, text: str) -> list[str]:
    """``line: module.name`` of each ``from <another project module> import _name``."""
    own = module_name(path)
    found = []
    for node in ast.walk(ast.parse(text, filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] in ("fewshot_seg", "label_tools") and node.module != own:
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        found.append(f"{node.lineno}: {node.module}.{alias.name}")
    return found


def _library_sources() -> dict[Path, str]:
    return {path: path.read_text(encoding="utf-8") for path in package_modules()}


def test_no_modules_import_each_other() -> None:
    cycles = import_cycles(import_graph(_library_sources()))
    assert not cycles, "modules that import each other:\n" + "\n".join(map(str, cycles))


def test_no_module_imports_another_modules_private_objects() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{hit}"
        for path, text in _library_sources().items()
        for hit in private_imports(path, text)
    ]
    assert not found, "private objects imported from another module:\n" + "\n".join(found)


def test_the_cycle_and_private_checks_see_what_they_forbid() -> None:
    """The checkers on made-up modules: a loop hidden by a lazy and a TYPE_CHECKING import."""
    a, b, c = (ROOT / "fewshot_seg" / "mapping" / f"{n}.py" for n in ("a_", "b_", "c_"))
    loop = {
        a: "def f():\n    from fewshot_seg.mapping.b_ import g\n",
        b: "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import c_\n",
        c: "from fewshot_seg.mapping.a_ import f\n",
    }
    assert import_cycles(import_graph(loop)) == [
        ["fewshot_seg.mapping.a_", "fewshot_seg.mapping.b_", "fewshot_seg.mapping.c_"]
    ]
    assert import_cycles(import_graph({**loop, c: "import numpy\n"})) == []
    assert private_imports(a, "from fewshot_seg.mapping.b_ import _helper, public\n") == [
        "1: fewshot_seg.mapping.b_._helper"
    ]
    assert private_imports(a, "from fewshot_seg.mapping.b_ import public, __version__\n") == []


def imports_of_test_modules(text: str) -> list[str]:
    """``line: name`` of each import of a test module (``test_*``) in a file's text."""
    found = []
    for node in ast.walk(ast.parse(text)):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        found += [f"{node.lineno}: {n}" for n in names if n.split(".")[-1].startswith("test_")]
    return found


def test_tests_share_helpers_through_tests_support_not_other_test_modules() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{hit}"
        for path in sorted((ROOT / "tests").rglob("*.py"))
        for hit in imports_of_test_modules(path.read_text(encoding="utf-8"))
    ]
    assert not found, "imports of other test modules (move the helper to tests/support):\n" + (
        "\n".join(found)
    )
    assert imports_of_test_modules("from test_train_data import make_color_dataset\n") == [
        "1: test_train_data"
    ]
    assert imports_of_test_modules("from tests.support.datasets import make\n") == []


def test_no_module_is_over_500_lines() -> None:
    long = []
    for path in package_modules():
        lines = path.read_text(encoding="utf-8").count("\n")
        if lines > MAX_LINES:
            long.append(f"{path.relative_to(ROOT)}: {lines} lines")
    assert not long, f"modules over {MAX_LINES} lines:\n" + "\n".join(long)


def repository_text_files() -> list[Path]:
    """The repository's files (not its tools' state or outputs), binary files left out."""
    files = []
    stack = [ROOT]
    while stack:
        folder = stack.pop()
        for entry in folder.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                if entry.name not in NOT_SCANNED and not entry.name.endswith(".egg-info"):
                    stack.append(entry)
            elif entry.is_file() and b"\0" not in entry.read_bytes()[:8192]:
                files.append(entry)
    return sorted(files)


def test_no_file_cites_a_design_document_outside_the_repository() -> None:
    # Spelt in two pieces so that this file does not cite it either.
    needles = ("DESIGN" + " section", "DESIGN" + ".md")
    citing = []
    for path in repository_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), 1):
            if any(needle in line for needle in needles):
                citing.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not citing, (
        "cite docs/ (formats.md, cli.md, training.md, evaluation.md), not a design file:\n"
        + "\n".join(citing)
    )


def test_the_package_does_not_import_the_test_support() -> None:
    using = [
        f"{path.relative_to(ROOT)}:{line}: {target}"
        for path in package_modules()
        for line, target in imported_modules(path)
        if target == "tests" or target.startswith("tests.")
    ]
    assert not using, "test support imported by the package:\n" + "\n".join(using)


@pytest.mark.parametrize(
    ("source", "imports", "violates"),
    [
        ("fewshot_seg/train/x.py", "from fewshot_seg.evaluate import metric", True),
        ("fewshot_seg/train/x.py", "from fewshot_seg.model.io import load_model", False),
        ("fewshot_seg/core/x.py", "def f():\n    from fewshot_seg.formats import dataset", True),
        ("label_tools/x.py", "from fewshot_seg.formats.images import read_label", True),
        ("fewshot_seg/formats/x.py", "import label_tools", False),
        ("fewshot_seg/mapping/x.py", "from ..select import ranking", True),
        ("fewshot_seg/mapping/x.py", "from . import fusion", False),
        ("fewshot_seg/__init__.py", "from fewshot_seg.cli import main", True),
    ],
)
def test_the_layer_check_sees_a_rightward_import(source: str, imports: str, violates: bool) -> None:
    """The checker itself, on a file's text: it must catch what the rules forbid."""
    path = ROOT / source
    own = layer_of(module_name(path))
    layers = [layer_of(name) for _, name in imported_modules(path, imports)]
    ranks = [RANK[layer] for layer in layers if layer is not None]
    assert (max(ranks) > RANK[own]) is violates


def test_the_layer_order_is_the_one_docs_architecture_states() -> None:
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert " < ".join(LAYERS) in page
    on_disk = {p.name for p in (ROOT / "fewshot_seg").iterdir() if (p / "__init__.py").is_file()}
    assert on_disk | {"label_tools"} == set(LAYERS)  # every package has its place, no stale one
