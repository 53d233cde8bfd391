"""Entry point of `fewshot`: the Typer app, the global --debug flag and error reporting.

Bad input raises :class:`~fewshot_seg.core.errors.FewshotError` anywhere in the library; here it
becomes exit code 2 and one line ``error: <path>: <what is wrong>`` on stderr (docs/cli.md,
"Errors and exit codes"). ``--debug`` lets the traceback through instead.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import TextIO

import typer

from fewshot_seg.cli import (
    data,
    demo,
    evaluate,
    experiment,
    export,
    labels,
    mapping,
    pseudo_label,
    select,
    synth,
    train,
)
from fewshot_seg.cli.common import use_plain_usage
from fewshot_seg.core.errors import FewshotError, FewshotWarning, Terminated
from fewshot_seg.core.parallel import stop_on_signals, stop_under_way

app = typer.Typer(
    name="fewshot",
    help="Few-shot semantic learning and 3D semantic mapping for off-road driving.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

_state = {"debug": False}


def package_version() -> str:
    """The installed package's version (its metadata), as ``fewshot --version`` prints it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fewshot-seg")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed: pip install -e .)"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"fewshot {package_version()}")
        raise typer.Exit()


@app.callback()
def _global(
    debug: bool = typer.Option(
        False, "--debug", help="Show tracebacks instead of one-line errors."
    ),
    version: bool = typer.Option(
        False,
        "--version",
        is_eager=True,
        callback=_print_version,
        help="Print the installed version and exit.",
    ),
) -> None:
    _state["debug"] = debug


# Registration order is the order of `fewshot --help`: the pipeline from labels to maps.
for module in (labels, data, train, evaluate, experiment, export, pseudo_label, mapping, select):
    module.register(app)
app.add_typer(
    synth.app, name="synth", help="Generate a synthetic multi-biome world with ground truth."
)
demo.register(app)
use_plain_usage(app)


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; used by the `fewshot` console script and `python -m fewshot_seg`."""
    args = sys.argv[1:] if argv is None else argv
    _state["debug"] = "--debug" in args
    with stop_on_signals(), warnings.catch_warnings():
        warnings.simplefilter("always", FewshotWarning)
        warnings.showwarning = _show_warning
        _run(args)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """A FewshotWarning is one ``warning: <path>: <what>`` line; others keep Python's form."""
    if issubclass(category, FewshotWarning):
        print(f"warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def _run(args: list[str]) -> None:
    try:
        app(args=args, prog_name="fewshot")
    except Terminated as stop:
        _report_stop(f"error: stopped by {stop}", stop.exit_code)
    except Exception as exc:
        if _state["debug"]:
            raise
        pending = stop_under_way()
        if pending is not None:  # the stop, turned into another error by C code it interrupted
            _report_stop(f"error: stopped by {pending}", pending.exit_code)
        if isinstance(exc, FewshotError):
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        # A bug, not bad input: still one line unless --debug.
        print(
            f"error: internal error: {type(exc).__name__}: {exc} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        sys.exit(1)


def _report_stop(line: str, code: int) -> None:
    """Say why the command stopped and exit ``code`` (128 + the signal).

    After SIGHUP the terminal may be gone: writing to it must not turn the exit code into
    Python's 120 (a failed flush at exit), so the streams go to /dev/null when it fails.
    """
    try:
        print(line, file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 (lives until exit)
    sys.exit(code)
