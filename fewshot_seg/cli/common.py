"""Shared pieces of the CLI: option parsers, the line a command prints, usage lines."""

from __future__ import annotations

from typing import TYPE_CHECKING, overload

import typer
import typer.core

from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    # The click that Typer vendors (typer._click): TyperCommand's methods take its Context.
    from typer._click import Context

    from fewshot_seg.evaluate.refine import GuidedRefinement


@overload
def parse_size(text: str, option: str) -> tuple[int, int]: ...
@overload
def parse_size(text: None, option: str) -> None: ...
@overload
def parse_size(text: str | None, option: str) -> tuple[int, int] | None: ...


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


class UsageCommand(typer.core.TyperCommand):
    """A command whose usage line names arguments as click and man pages do.

    This Typer wraps every required argument in braces (``{src}``, and ``{{a,b}}`` around a
    metavar that has its own): a usage line reads ``fewshot remap [OPTIONS] REMAP SRC DST``
    instead, ``[NAME]`` for an optional argument and ``NAME...`` for a repeated one.
    """

    def collect_usage_pieces(self, ctx: Context) -> list[str]:
        """The usage line's pieces: options metavar, then each argument's plain metavar."""
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":  # Typer's are no click.Argument
                pieces.extend(param.get_usage_pieces(ctx))
                continue
            name = param.metavar or (param.name or "").upper()
            if param.nargs != 1 and not param.metavar:
                name += "..."
            pieces.append(name if param.required or param.metavar else f"[{name}]")
        return pieces


def use_plain_usage(app: typer.Typer) -> None:
    """Give every command of ``app`` and of its sub-apps :class:`UsageCommand` usage lines."""
    for info in app.registered_commands:
        if info.cls in (None, typer.core.TyperCommand):
            info.cls = UsageCommand
    for group in app.registered_groups:
        if group.typer_instance is not None:
            use_plain_usage(group.typer_instance)


def refine_option(name: str) -> GuidedRefinement | None:
    """``--refine``'s settings, or a one-line error naming the flag."""
    from fewshot_seg.evaluate.refine import refinement

    try:
        return refinement(name)
    except ValueError as exc:
        raise FewshotError("--refine", str(exc)) from None
