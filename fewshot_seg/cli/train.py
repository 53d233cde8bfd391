"""`fewshot train`: class-weighted cross-entropy fine-tuning of Segmenter.

Multi-GPU / multi-node: ``torchrun --nproc_per_node N -m fewshot_seg train ...``.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from fewshot_seg.cli.common import echo_written
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    from fewshot_seg.train.composition import Composition


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}"


def _miou(value: float | None) -> str:
    return "-" if value is None or value != value else f"{value:.2f}"


def epoch_line(event: dict[str, Any]) -> str:
    """The plain line printed per epoch off a terminal (nohup, CI, SLURM logs)."""
    return (
        f"epoch {event['epoch']}/{event['epochs']}  loss {event['train_loss']:.4f}  "
        f"lr {event['lr']:.2e}  val mIoU {_miou(event['val_miou'])}  "
        f"{event['images_per_s']:.1f} img/s  ETA {_duration(event['eta_s'])}"
    )


@contextlib.contextmanager
def _training_progress() -> Iterator[Callable[[dict[str, Any]], None]]:
    """On a terminal, a rich bar over the whole run (epoch, loss, lr, images/s, last val mIoU, ETA).

    Above it, and elsewhere alone, one plain line per epoch on stderr. Notices and warnings
    are printed either way. Off a terminal step events are ignored, so the loop's loss tensor
    is never read per step (reading it would sync a GPU).
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)

    def message(event: dict[str, Any]) -> bool:
        if event.get("kind") in ("notice", "warning"):
            prefix = "warning: " if event["kind"] == "warning" else ""
            console.print(f"{prefix}{event['text']}", markup=False, highlight=False, soft_wrap=True)
            return True
        return False

    if not console.is_terminal:

        def plain(event: dict[str, Any]) -> None:
            if not message(event) and event.get("kind") == "epoch":
                print(epoch_line(event), file=sys.stderr, flush=True)

        yield plain
        return
    columns = (
        TextColumn("[bold]epoch {task.fields[epoch]}"),
        BarColumn(),
        TextColumn("loss {task.fields[loss]:.4f}  lr {task.fields[lr]:.2e}"),
        TextColumn("val mIoU {task.fields[miou]}"),
        TextColumn("{task.fields[ips]:.1f} img/s"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("train", total=None, epoch="-", loss=0.0, lr=0.0, ips=0.0, miou="-")

        def update(event: dict[str, Any]) -> None:
            if message(event):
                return
            if event.get("kind") == "epoch":
                bar.update(task, miou=_miou(event["val_miou"]))
                # The epoch's line stays above the live bar, a history on the screen (as
                # mmengine's logger keeps one), the line off a terminal prints too.
                console.print(epoch_line(event), markup=False, highlight=False, soft_wrap=True)
            if event.get("kind") != "step":
                return
            done = (event["epoch"] - 1) * event["steps"] + event["step"]
            bar.update(
                task,
                completed=done,
                total=event["steps"] * event["epochs"],
                epoch=f"{event['epoch']}/{event['epochs']}",
                loss=float(event["loss"]),
                lr=event["lr"],
                ips=event["images_per_s"],
            )

        yield update


def _from_mmseg(
    source: Path, out: Path, overrides: list[str], epochs: int | None, overwrite: bool
) -> None:
    """``--from-mmseg``: write the training config equivalent to an mmseg config."""
    import yaml

    from fewshot_seg.core.atomic import atomic_write_text
    from fewshot_seg.train.from_mmseg import mmseg_train_config

    if out.exists() and not overwrite:
        raise FewshotError(out, "exists (--overwrite replaces it)")
    config, notes = mmseg_train_config(source, overrides, epochs)
    header = "".join(f"# {line}\n" for line in notes)
    atomic_write_text(out, header + yaml.safe_dump(config.to_dict(), sort_keys=False))
    echo_written(out)


def train(
    config: str | None = typer.Argument(
        None, metavar="CONFIG", help="Training config: a name in configs/train or a YAML."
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
        False,
        "--resume",
        help="Continue the run in --out from its last state; a run with no state yet (or "
        "no folder) starts from the beginning, so a requeued job can repeat its command. "
        "A CONFIG, --set or data other than the run's is refused; --epochs (and --set "
        "workers / cache_mb / device) change it and are recorded in its config.yaml.",
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing run folder (not one being trained)."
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
    from_mmseg: Path | None = typer.Option(
        None,
        "--from-mmseg",
        metavar="MMSEG_CONFIG.py",
        help="Write the training config equivalent to this mmsegmentation config to --out "
        "(a .yaml; read, never run; an option it cannot reproduce is refused by name), "
        "instead of training. --epochs gives an IterBasedTrainLoop's length, --set applies.",
    ),
) -> None:
    """Fine-tune Segmenter on sparse labels.

    Few-shot compositions, exact resume, multi-GPU through torchrun.
    """
    if from_mmseg is not None:
        given = [
            name
            for name, value in (
                ("CONFIG", config),
                ("--data", data),
                ("--in-biome", in_biome),
                ("--shots", shots),
                ("--resume", resume),
            )
            if value
        ]
        if given:
            raise FewshotError(
                "--from-mmseg",
                f"writes a config only, without {', '.join(given)}: then "
                f"fewshot train {out} --data ...",
            )
        _from_mmseg(from_mmseg, out, overrides, epochs, overwrite)
        return
    if config is None:
        raise FewshotError("CONFIG", "missing: a name in configs/train, a YAML or --from-mmseg")
    from fewshot_seg.core.schema import parse_override
    from fewshot_seg.formats.run_folder import RunFolder
    from fewshot_seg.train import compose, load_train_config, train_run
    from fewshot_seg.train.preemption import Preempted
    from fewshot_seg.train.start import resume_changes

    resolved = composition = changes = None
    continuing = resume and RunFolder(out).config.is_file()
    # With --resume the run folder's own config and composition make the continuation exact;
    # the command's CONFIG and data start the run when there is no folder yet.
    if resume and not continuing and not data and in_biome is None:
        raise FewshotError(
            out, "nothing to resume: no run here (give the run's CONFIG and --data to start it)"
        )

    def composed(seed: int, val_fraction: float) -> Composition:
        return compose(
            [str(d) for d in data],
            in_biome=in_biome,
            shots=shots,
            seed=seed,
            val_fraction=val_fraction,
        )

    if continuing:
        # What the command says must be what the run trains: a change is refused, naming it,
        # except epochs and loading, which it names (applied and recorded in config.yaml).
        command = load_train_config(config, overrides, check_files=False)
        if epochs is not None:
            command = command.model_copy(update={"epochs": epochs})
        named = {".".join(parse_override(text)[0]) for text in overrides}
        named |= {"epochs"} if epochs is not None else set()
        stated = None
        if data or in_biome is not None or shots is not None:
            stated = composed(command.seed, command.in_biome_val_fraction)
        changes = resume_changes(
            RunFolder(out), command, named, composition=stated, config_name=config
        )
    else:
        resolved = load_train_config(config, overrides)
        composition = composed(resolved.seed, resolved.in_biome_val_fraction)
    try:
        with _training_progress() as progress:
            result = train_run(
                out,
                config=resolved,
                composition=composition,
                resume=resume,
                epochs=epochs,
                changes=changes,
                progress=progress,
                overwrite=overwrite,
            )
    except Preempted as stopped:
        print(f"stopped: {stopped}", file=sys.stderr)
        raise typer.Exit(stopped.exit_code) from None
    import torch.distributed as dist

    if not dist.is_initialized() or dist.get_rank() == 0:
        best = "n/a" if result.best_miou is None else f"{result.best_miou:.2f}"
        typer.echo(f"trained {result.epochs_done} epochs, best val mIoU {best}")
        echo_written(result.run)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("train")(train)
