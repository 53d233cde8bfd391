"""The documentation's own contracts: its links resolve and docs/cli.md lists every command.

Links are checked as GitHub renders them: a relative path must exist, and an ``#anchor`` must
be the slug of a heading of the target page (lower case, punctuation dropped, spaces to
hyphens).
"""

from __future__ import annotations

import importlib
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import typer.main

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.DOTALL | re.MULTILINE)


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading (``## The 0.5 rule`` -> ``the-05-rule``)."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)  # keeps letters, digits, _, - and spaces
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The heading anchors of a page, with GitHub's ``-1``, ``-2`` suffixes for repeats."""
    seen: dict[str, int] = {}
    found = set()
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        match = re.match(r"#{1,6} (.+)", line)
        if not match:
            continue
        slug = github_slug(match.group(1))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        found.add(slug if count == 0 else f"{slug}-{count}")
    return found


def links(page: Path) -> list[str]:
    """Every Markdown link target of a page outside code blocks."""
    return LINK.findall(FENCE.sub("", page.read_text(encoding="utf-8")))


def test_github_slug_follows_github() -> None:
    assert github_slug("The 0.5 rule") == "the-05-rule"
    assert github_slug("Scoring a map: `fewshot map-eval MAP LOG --out DIR`") == (
        "scoring-a-map-fewshot-map-eval-map-log---out-dir"
    )
    assert (
        github_slug("The demo (`fewshot demo`, `make demo`)") == "the-demo-fewshot-demo-make-demo"
    )


def test_every_relative_link_and_anchor_resolves() -> None:
    broken = []
    checked = 0
    for page in PAGES:
        for target in links(page):
            checked += 1
            if re.match(r"[a-z]+:", target):  # https:, mailto: ...
                continue
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / path_part).resolve() if path_part else page
            where = f"{page.relative_to(ROOT)}: ({target})"
            if not dest.exists():
                broken.append(f"{where}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{where}: no heading with that anchor")
    assert not broken, "broken links:\n" + "\n".join(broken)
    assert checked > 50  # the pages really were read


def test_docs_cli_lists_every_command() -> None:
    from fewshot_seg.cli.main import app

    group = typer.main.get_command(app)
    commands = []
    for name, command in group.commands.items():  # a click group (Typer may vendor click)
        if hasattr(command, "commands"):
            commands += [f"fewshot {name} {sub}" for sub in command.commands]
        else:
            commands.append(f"fewshot {name}")
    page = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `(fewshot [a-z-]+(?: [a-z][a-z-]*)?)", page, re.MULTILINE))
    # convert-log's sub-commands share one row: `fewshot convert-log bag|rellis|kitti`.
    listed |= {
        f"fewshot convert-log {sub}"
        for row in re.findall(r"`fewshot convert-log ([a-z|\\]+)", page)
        for sub in row.replace("\\", "").split("|")
    }
    missing = sorted(set(commands) - listed)
    assert not missing, f"docs/cli.md does not list: {', '.join(missing)}"
    assert len(commands) > 15  # the app really was read


PYTHON_NAME = re.compile(r"\b(?:fewshot_seg|label_tools)(?:\.[A-Za-z_]\w*)+")
REPO_PATH = re.compile(r"\b(?:fewshot_seg|label_tools|configs|tests|benchmarks|docs)/[\w./-]*\w")


def resolves(dotted: str) -> bool:
    """Whether a dotted name is a module of the project or an attribute of one."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError as exc:
            if exc.name and not exc.name.startswith(("fewshot_seg", "label_tools")):
                return True  # an optional dependency is missing here: cannot tell
            continue
        try:
            for attribute in parts[k:]:
                obj = getattr(obj, attribute)
        except AttributeError:
            return False
        return True
    return False


def test_every_python_name_the_docs_cite_exists() -> None:
    missing = sorted(
        f"{page.relative_to(ROOT)}: {name}"
        for page in PAGES
        for name in set(PYTHON_NAME.findall(page.read_text(encoding="utf-8")))
        if not resolves(name)
    )
    assert not missing, "names the docs cite that the code lacks:\n" + "\n".join(missing)


def test_every_repository_path_the_docs_cite_exists() -> None:
    missing = sorted(
        f"{page.relative_to(ROOT)}: {path}"
        for page in PAGES
        for path in set(REPO_PATH.findall(page.read_text(encoding="utf-8")))
        if not (ROOT / path).exists()
    )
    assert not missing, "paths the docs cite that the repository lacks:\n" + "\n".join(missing)


#: The folders and files the README's examples write at the top of a checkout.
README_OUTPUTS = [
    "data/ycor", "logs/rellis-00004", "maps/rellis-00004", "runs/exp", "overlays",
    "preds", "picks", "eval-any-model", "composition.md", "model.onnx",
]  # fmt: skip


def test_the_readme_example_outputs_are_git_ignored() -> None:
    """Issue 31 item 8: following the README leaves ``git status`` clean."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for path in README_OUTPUTS:
        assert path in readme, path  # still an example of the README
    result = subprocess.run(
        ["git", "check-ignore", "--no-index", *README_OUTPUTS],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    ignored = set(result.stdout.split())
    assert ignored == set(README_OUTPUTS), sorted(set(README_OUTPUTS) - ignored)
    kept = subprocess.run(
        ["git", "check-ignore", "--no-index", "tests/fixtures/data", "configs/remaps/yamaha.yaml"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert kept.stdout == ""  # only the top-level folders are ignored


def test_make_setup_installs_the_tensorboard_and_viz_extras() -> None:
    """The TensorBoard log (docs/training.md) and `fewshot map --rerun` are tested after setup.

    Issue 31 item 8 and issue 30 item 6: an optional feature whose extra setup leaves out is
    never tested on a fresh clone (its test skips).
    """
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    extras = re.search(r"pip install --quiet -e '\.\[([a-z,]+)\]'", makefile)
    assert extras is not None
    assert {"tensorboard", "viz"} <= set(extras.group(1).split(","))
