"""`fewshot demo`: the whole pipeline on the built-in synthetic world, with a report."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written, parse_size, refine_option
from fewshot_seg.workflows.demo_options import DemoOptions

_DEFAULTS = DemoOptions()


def demo(
    out: Path = typer.Option(
        Path("runs/demo"), help="Output folder (an earlier demo's is replaced)."
    ),
    images: int = typer.Option(_DEFAULTS.images, min=10, help="Images rendered per biome."),
    size: str = typer.Option(
        "x".join(map(str, _DEFAULTS.size)), metavar="WxH", help="Image and camera size."
    ),
    epochs: int = typer.Option(
        _DEFAULTS.epochs, min=1, help="Training epochs of the zero-shot (out-of-biome) run."
    ),
    finetune_epochs: int = typer.Option(
        _DEFAULTS.finetune_epochs,
        min=1,
        help="Training epochs of each few-shot run (from the zero-shot run's encoder).",
    ),
    shots: list[int] = typer.Option(
        list(_DEFAULTS.shots), help="In-biome samples of a few-shot run (repeatable)."
    ),
    seed: int = typer.Option(_DEFAULTS.seed, help="Seed of every generated piece and of training."),
    threads: int = typer.Option(
        _DEFAULTS.threads, min=0, help="Torch CPU threads (0 = the faster of 1 and all, timed)."
    ),
    semantic_range: float = typer.Option(
        _DEFAULTS.semantic_range,
        min=0,
        help="Map: points farther than this (m) add geometry but no class (0 = no limit).",
    ),
    jobs: int = typer.Option(
        _DEFAULTS.jobs,
        min=0,
        help="Processes at once: few-shot runs trained, world pieces rendered (0 = one per core).",
    ),
    rate: float = typer.Option(
        _DEFAULTS.rate_hz, min=0.1, help="The drives' scan and camera rate (Hz)."
    ),
    azimuth_steps: int = typer.Option(
        _DEFAULTS.azimuth_steps, min=90, help="The drives' LiDAR firings per revolution."
    ),
    model_scale: int = typer.Option(
        _DEFAULTS.model_scale,
        min=1,
        help="The model validates and segments the images at this multiple of --size.",
    ),
    refine: str = typer.Option(
        _DEFAULTS.refine,
        metavar="none|guided",
        help="The models' probabilities guided-filtered by the image before they are scored "
        "and mapped (fewshot eval / map --refine), or none.",
    ),
    select_config: str = typer.Option(
        _DEFAULTS.select_config,
        "--select-config",
        help="The fewshot select config that picks the shots (configs/select/NAME.yaml or a path).",
    ),
    overrides: list[str] = typer.Option(
        [],
        "--set",
        metavar="KEY=VALUE",
        help="Training config override for every run, e.g. sampling.mode=uniform (repeatable).",
    ),
) -> None:
    """Run the whole pipeline on a synthetic world.

    Writes OUT/report.md with the segmentation and map tables and their pictures, and
    OUT/summary.json with the figures.
    """
    from rich.console import Console

    from fewshot_seg.cli.progress import progress_bar
    from fewshot_seg.workflows.demo import run_demo

    console = Console(stderr=True)
    options = DemoOptions(
        images=images,
        size=parse_size(size, "--size"),
        epochs=epochs,
        finetune_epochs=finetune_epochs,
        shots=tuple(shots),
        seed=seed,
        threads=threads,
        semantic_range=semantic_range,
        overrides=tuple(overrides),
        select_config=select_config,
        jobs=jobs,
        rate_hz=rate,
        azimuth_steps=azimuth_steps,
        model_scale=model_scale,
        refine=refine,
    )
    refine_option(refine)  # a bad name is a one-line error before anything is written
    with progress_bar("demo") as advance:

        def step(stage: int, stages: int, text: str) -> None:
            advance(stage - 1, stages, text)
            if not console.is_terminal:  # logs get one line per stage instead of a bar
                console.print(f"demo [{stage}/{stages}]: {text}", highlight=False)

        report = run_demo(out, options, step=step)
    echo_written(report)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("demo")(demo)
