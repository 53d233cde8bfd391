"""`fewshot select`: mine a drive for the frames worth labelling next."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli import fleet as fleet_cli
from fewshot_seg.cli.common import echo_written, parse_size
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.errors import FewshotError


def select(
    sources: list[Path] = typer.Argument(
        None,
        metavar="SOURCE...",
        help="A log folder, or a folder of images; several logs, or a quoted glob, select "
        "in each of a fleet's logs: one output folder per log in --out.",
    ),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="Model checkpoint."),
    out: Path | None = typer.Option(None, "--out", help="Output folder."),
    budget: int | None = typer.Option(None, "--budget", help="Number of frames to pick."),
    camera: str | None = typer.Option(None, help="Log camera (default: the first)."),
    interventions: Path | None = typer.Option(
        None, "--interventions", help="CSV with a stamp_ns column of human interventions."
    ),
    min_gap: float = typer.Option(2.0, "--min-gap", help="Seconds between any two picks."),
    against: list[Path] = typer.Option(
        [], "--against", help="Dataset of the training images, for novelty (repeatable)."
    ),
    config: str = typer.Option(
        "default", "--config", help="Scoring YAML (configs/select/) or name."
    ),
    overrides: list[str] = typer.Option(
        [],
        "--set",
        metavar="KEY=VALUE",
        help="Override a scoring config value: key.sub=value (YAML value), repeatable.",
    ),
    scale: str | None = typer.Option(
        None,
        metavar="WxH",
        help="Resize the frames to WxH for the model [default: the size the checkpoint was "
        "validated at, else their own].",
    ),
    batch: int = typer.Option(4, "--batch", help="Frames per forward pass."),
    device: str = typer.Option("auto", help="auto, cpu, cuda, cuda:1, mps."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
    status: Path | None = fleet_cli.STATUS,
    launcher: str = fleet_cli.LAUNCHER,
    jobs: int = fleet_cli.JOBS,
    slurm_partition: str | None = fleet_cli.PARTITION,
    cpus_per_run: int = fleet_cli.CPUS,
    gpus_per_run: int = fleet_cli.GPUS,
    time_min: int = fleet_cli.TIME_MIN,
    array_parallelism: int = fleet_cli.PARALLELISM,
    submitit_cluster: str | None = fleet_cli.CLUSTER,
) -> None:
    """Pick the frames to label next: reverses, interventions, doubt, novelty.

    Writes the picks with CVAT and LabelMe pre-annotations, selection.csv and preview.png
    (for a fleet of logs, one such folder per log).
    """
    from fewshot_seg.evaluate.inference import choose_scale
    from fewshot_seg.select.ranking import load_select_config
    from fewshot_seg.select.selection import SelectOptions, select_frames

    if status is not None:
        fleet_cli.print_status(status)
        return
    if not sources:
        raise FewshotError("SOURCE", "missing: a log folder or a folder of images")
    if checkpoint is None:
        raise FewshotError("--checkpoint", "missing: the model checkpoint")
    if out is None:
        raise FewshotError("--out", "missing: the output folder")
    if budget is None:
        raise FewshotError("--budget", "missing: the number of frames to pick")
    launch = fleet_cli.launch_options(
        launcher=launcher,
        jobs=jobs,
        partition=slurm_partition,
        cpus=cpus_per_run,
        gpus=gpus_per_run,
        time_min=time_min,
        parallelism=array_parallelism,
        cluster=submitit_cluster,
    )

    # The config first: a bad --set is named before the checkpoint is read.
    settings = load_select_config(config, overrides)
    choice = choose_scale(checkpoint, parse_size(scale, "--scale"))
    options = SelectOptions(
        budget=budget,
        camera=camera,
        interventions=interventions,
        min_gap_s=min_gap,
        against=tuple(against),
        scale=choice.scale,
        batch=batch,
        device=device,
    )
    if fleet_cli.is_fleet(sources, launch):
        from fewshot_seg.workflows.fleet import select_log

        fleet_cli.run_fleet_command(
            "select",
            sources,
            out,
            select_log,
            (checkpoint, options, settings),
            launch,
            overwrite=overwrite,
            record={"checkpoint": str(checkpoint), "budget": budget, "config": config},
        )
        return
    source = sources[0]  # one source: not a fleet
    with progress_bar("select", notice=choice.notice(checkpoint)) as advance:

        def step(stage: str, done: int, total: int) -> None:
            advance(done, total, stage)

        selection = select_frames(
            source,
            checkpoint,
            out,
            options=options,
            config=settings,
            overwrite=overwrite,
            progress=step,
        )
    reasons = selection["reason"].value_counts()
    summary = ", ".join(f"{count} {reason}" for reason, count in reasons.items())
    echo_written(f"{out} ({len(selection)} frames: {summary}; frames segmented at {choice.text})")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("select")(select)
