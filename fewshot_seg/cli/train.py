"""`fewshot train`: class-weighted cross-entropy fine-tuning of Segmenter.

Multi-GPU / multi-node: ``torchrun --nproc_per_node N -m fewshot_seg train ...``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import typer

from fewshot_seg.cli.common import echo_written


@contextlib.contextmanager
def _training_bar() -> Iterator[Callable[[dict[str, Any]], None] | None]:
    """A rich bar over the whole run: epoch, loss, lr, images/s, ETA (only on a terminal;
    elsewhere None, so the loop does not even read the loss per step)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    if not console.is_terminal:
        yield None
        return
    columns = (
        TextColumn("[bold]epoch {task.fields[epoch]}"),
        BarColumn(),
        TextColumn("loss {task.fields[loss]:.4f}  lr {task.fields[lr]:.2e}"),
        TextColumn("{task.fields[ips]:.1f} img/s"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("train", total=None, epoch="-", loss=0.0, lr=0.0, ips=0.0)

        def update(event: dict[str, Any]) -> None:
            if event.get("kind") != "step":
                return
            done = (event["epoch"] - 1) * event["steps"] + event["step"]
            bar.update(
                task,
                completed=done,
                total=event["steps"] * event["epochs"],
                epoch=f"{event['epoch']}/{event['epochs']}",
                loss=event["loss"],
                lr=event["lr"],
                ips=event["images_per_s"],
            )

        yield update


def train(
    config: str = typer.Argument(
        ..., metavar="CONFIG", help="Training config: a name in configs/train or a YAML."
    ),
    data: list[Path] = typer.Option(
        [], "--data", metavar="DATASET", help="Out-of-biome dataset folder (repeatable)."
    ),
    out: Path = typer.Option(
        ..., "--out", metavar="RUN", help="Run folder to create (or continue)."
    ),
    epochs: int | None = typer.Option(
        None, "--epochs", min=1, metavar="N", help="Override the epochs."
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Continue the run in --out from its last epoch."
    ),
    overrides: list[str] = typer.Option(
        [],
        "--set",
        metavar="KEY=VALUE",
        help="Override a config value: key.sub=value (YAML value).",
    ),
    in_biome: Path | None = typer.Option(
        None,
        "--in-biome",
        metavar="DATASET",
        help="In-biome dataset: N samples of it, split 80/20 train/val.",
    ),
    shots: int | None = typer.Option(
        None, "--shots", min=1, metavar="N", help="N in-biome samples."
    ),
) -> None:
    """Fine-tune Segmenter on sparse labels.

    Few-shot compositions, exact resume, multi-GPU through torchrun.
    """
    from fewshot_seg.train import compose, load_train_config, train_run

    if resume:
        # The run folder's own config and composition make the continuation exact.
        with _training_bar() as progress:
            result = train_run(out, resume=True, epochs=epochs, progress=progress)
    else:
        resolved = load_train_config(config, overrides)
        composition = compose(
            [str(d) for d in data],
            in_biome=in_biome,
            shots=shots,
            seed=resolved.seed,
            val_fraction=resolved.in_biome_val_fraction,
        )
        with _training_bar() as progress:
            result = train_run(
                out, config=resolved, composition=composition, epochs=epochs, progress=progress
            )
    import torch.distributed as dist

    if not dist.is_initialized() or dist.get_rank() == 0:
        best = "n/a" if result.best_miou is None else f"{result.best_miou:.2f}"
        typer.echo(f"trained {result.epochs_done} epochs, best val mIoU {best}")
        echo_written(result.run)


def register(app: typer.Typer) -> None:
    app.command("train")(train)
