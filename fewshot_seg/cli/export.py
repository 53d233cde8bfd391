"""`fewshot export`: a checkpoint as ONNX, checked against onnxruntime where installed."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written


def export(
    checkpoint: Path = typer.Argument(..., help="Model checkpoint."),
    onnx: Path = typer.Option(..., "--onnx", help="ONNX file to write (dynamic batch, H, W)."),
    opset: int = typer.Option(17, help="ONNX opset version."),
    check: bool = typer.Option(True, help="Compare with onnxruntime when it is installed."),
) -> None:
    """Export a checkpoint to ONNX (dynamic height/width).

    Checked against onnxruntime where installed.
    """
    from fewshot_seg.model.onnx_export import export_onnx

    result = export_onnx(checkpoint, onnx, opset=opset, check=check)
    if result.max_abs_diff is not None:
        typer.echo(
            f"onnxruntime matches torch: max |logit difference| {result.max_abs_diff:.2e} "
            f"on {', '.join(result.checked)}"
        )
    elif check:
        typer.echo("onnxruntime not installed: not checked (pip install onnxruntime)")
    for note in result.notes:
        typer.echo(f"note: {note}", err=True)
    echo_written(onnx)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("export")(export)
