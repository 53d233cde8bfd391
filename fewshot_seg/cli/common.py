"""Shared pieces of the CLI: the not-yet-landed stub and option parsers."""

from __future__ import annotations

from typing import Any

import typer

from fewshot_seg.errors import FewshotError, NotImplementedYet

# Stubs accept any arguments, so that a user gets "not implemented yet" rather than a usage
# error about options the real command will have.
STUB_SETTINGS: dict[str, Any] = {"allow_extra_args": True, "ignore_unknown_options": True}


def not_landed(command: str, issue: str) -> None:
    """Stop a command whose issue has not landed: exit 2 with one line, never a fake result."""
    raise NotImplementedYet(command, issue)


def parse_size(text: str | None, option: str) -> tuple[int, int] | None:
    """Parse ``WxH`` (e.g. ``960x600``) into (width, height)."""
    if text is None:
        return None
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise FewshotError(option, f"expected WxH with positive integers, got {text!r}")
    return int(parts[0]), int(parts[1])


def echo_written(path: object) -> None:
    """The one line a successful command prints about its output."""
    typer.echo(f"wrote {path}")
