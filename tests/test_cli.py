"""The CLI skeleton: every command listed, errors one line, --debug traces, usage lines."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO

COMMANDS = [
    "ingest", "sparsify", "remap", "stats", "train", "eval",
    "predict", "pseudo-label", "map", "map-eval", "synth", "demo",
]  # fmt: skip


def test_help_lists_every_command_with_a_one_line_help(cli):
    result = cli("--help")
    assert result.code == 0
    listed = {}
    section = result.stdout.split("Commands:")[1]
    for line in section.splitlines():
        parts = line.split(None, 1)
        if len(parts) == 2:
            listed[parts[0]] = parts[1]
    for command in COMMANDS:
        assert command in listed, command
        assert listed[command].strip(), command


def test_debug_shows_the_traceback(tmp_path):
    missing = tmp_path / "nothing"
    plain = subprocess.run(
        [sys.executable, "-m", "fewshot_seg", "stats", str(missing)],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert plain.returncode == 2
    assert plain.stderr.strip() == f"error: {missing}: no such dataset folder"
    debug = subprocess.run(
        [sys.executable, "-m", "fewshot_seg", "--debug", "stats", str(missing)],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert debug.returncode != 0
    assert "Traceback" in debug.stderr and "FewshotError" in debug.stderr


def test_console_script_is_installed():
    from pathlib import Path

    script = Path(sys.executable).parent / "fewshot"
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "remap" in result.stdout


def _all_commands() -> list[list[str]]:
    from fewshot_seg.cli.main import app

    found = [[c.name] for c in app.registered_commands]
    for group in app.registered_groups:
        found += [[group.name, c.name] for c in group.typer_instance.registered_commands]
    return found


def test_usage_lines_name_arguments_plainly(cli):
    """Issue 18: usage lines read 'REMAP SRC DST', not '{{yamaha,rellis,ours10}} {src} {dst}'.

    A flag that is already negative has no '--no-no-' twin.
    """
    usages = {}
    for words in _all_commands():
        result = cli(*words, "--help")
        assert result.code == 0, words
        usages[" ".join(words)] = result.stdout.splitlines()[0]
        assert "{" not in result.stdout.splitlines()[0], (words, usages)
        assert "--no-no-" not in result.stdout, words
    assert usages["remap"] == "Usage: fewshot remap [OPTIONS] REMAP SRC DST"
    assert usages["stats"] == "Usage: fewshot stats [OPTIONS] DATASETS..."
    assert usages["eval"] == "Usage: fewshot eval [OPTIONS] [CHECKPOINT] DATASET"
    assert usages["convert-log bag"] == "Usage: fewshot convert-log bag [OPTIONS] BAG... DST"


def test_version_is_the_installed_package_metadata(cli):
    """Issue 31 item 8: ``fewshot --version`` prints the metadata's version and exits 0."""
    from importlib.metadata import version

    result = cli("--version")
    assert result.code == 0, result.stderr
    assert result.stdout == f"fewshot {version('fewshot-seg')}\n"
    assert cli("--version", "stats").stdout == result.stdout  # eager: before any command


#: Libraries only the commands that segment, train or map need; `fewshot --help` and the
#: label and synthetic-data commands start without them (torch alone is ~2 s of start-up,
#: and a command without it starts its worker pools by fork, not through a fork server).
HEAVY = ("torch", "timm", "torchvision")


def test_the_cli_and_a_label_command_start_without_torch(tmp_path):
    probe = (
        "import sys, atexit\n"
        f"atexit.register(lambda: print(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n"
        "from fewshot_seg.cli.main import main\n"
        "main(sys.argv[1:])\n"
    )

    def loaded(*args: str, first: str = "") -> str:
        run = subprocess.run([sys.executable, "-c", first + probe, *args], capture_output=True,
                             text=True, cwd=REPO)  # fmt: skip
        return run.stdout.strip().splitlines()[-1]

    assert loaded("--help") == "[]"
    assert loaded("stats", str(tmp_path / "nothing")) == "[]"  # the error path too
    # The control: the probe sees an import of torch.
    assert loaded("--help", first="import torch\n") == "['torch']"
