"""`fewshot remap`, `fewshot stats`: source datasets into dataset folders, and their table."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written, parse_size
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError


def remap(
    remap_name: str = typer.Argument(
        ...,
        metavar="REMAP",
        help="Remap table: yamaha, rellis, ours10 (configs/remaps/) or a YAML path.",
    ),
    src: Path = typer.Argument(..., help="Source root (or an ours10 dataset folder)."),
    dst: Path = typer.Argument(..., help="Dataset folder to write."),
    crop_bottom: int = typer.Option(0, help="Rows removed from the bottom of image and label."),
    resize: str | None = typer.Option(None, metavar="WxH", help="Resize (labels nearest)."),
    sample: int | None = typer.Option(None, help="Keep a random subset of N samples."),
    seed: int = typer.Option(0, help="Seed of --sample."),
    protocol: str | None = typer.Option(
        None, help="Preset of the remap config, e.g. paper-test (the paper's test set)."
    ),
    list_file: Path | None = typer.Option(
        None, "--list", help="Release split list: lines of '<image> <label>' relative to SRC."
    ),
    split: str | None = typer.Option(None, help="Split for samples the layout gives none."),
    keep_split: list[str] = typer.Option([], help="Keep only samples of this split (repeatable)."),
    biome: str | None = typer.Option(None, help="Biome column (default: the remap config's)."),
    workers: int = typer.Option(0, help="Processes (0 = every core)."),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Remap YCOR / RELLIS-3D / ours10 labels to the 6 classes.

    Writes a dataset folder in offroad6 by the remap table of configs/remaps/NAME.yaml.
    """
    from fewshot_seg.core.ontology import load_remap
    from fewshot_seg.labels.remap import RemapOptions, protocol_options, remap_dataset

    table = load_remap(remap_name)
    options = RemapOptions(
        crop_bottom=crop_bottom,
        resize=parse_size(resize, "--resize"),
        sample=sample,
        seed=seed,
        keep_splits=tuple(keep_split),
        split=split,
        biome=biome,
        workers=workers,
    )
    if sample is not None and sample <= 0:
        raise FewshotError("--sample", "must be a positive number")
    if protocol:
        options = protocol_options(table, protocol, options)
    with progress_bar("remap") as advance:
        count = remap_dataset(
            table,
            src,
            dst,
            options=options,
            list_file=list_file,
            overwrite=overwrite,
            progress=advance,
        )
    echo_written(f"{dst} ({count} samples, {table.target.name})")


def stats(
    datasets: list[Path] = typer.Argument(..., help="One or more dataset folders."),
    by: str = typer.Option("biome", help="Rows per biome, source or split."),
    out: Path | None = typer.Option(None, help="Also write the table (.md or .csv)."),
    workers: int = typer.Option(0, help="Processes (0 = every core)."),
) -> None:
    """The dataset composition table (per biome and total).

    Images, % of pixels labelled and % of labelled pixels in each class.
    """
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from fewshot_seg.labels.stats import dataset_stats, short_names, write_table

    if out is not None and out.suffix not in (".md", ".csv"):
        raise FewshotError(out, "--out must end in .md or .csv")
    if out is not None:
        refuse_output_inside_inputs(out, datasets)
    table = dataset_stats(datasets, by=by, workers=workers)
    # Short headers and no borders, so that even ours10's 10 classes fit in 80 columns
    # uncut; the full names are in the legend and the --out file.
    names = [c.removesuffix("_pct") for c in table.columns]
    headers = ["imgs", "lab%", *short_names(names[2:])]  # images, labelled, the classes
    view = Table(
        title="Dataset composition (% of labelled pixels per class)",
        box=box.SIMPLE_HEAD,
        padding=(0, 0),
    )
    view.add_column(by, no_wrap=True)
    for header in headers:
        view.add_column(header, justify="right", no_wrap=True)
    for name, row in table.iterrows():
        cells = [str(int(row["images"]))] + [
            "–" if v != v else f"{v:.1f}" for v in row.drop("images").astype(float)
        ]
        view.add_row(str(name), *cells)
    console = Console()
    # Never cut a value: a table wider than the terminal wraps instead.
    needed = Console(width=10_000).measure(view).maximum
    console.width = max(console.width, needed)
    console.print(view)
    legend = [f"{h} = {n}" for h, n in zip(headers, names, strict=True) if h != n]
    if legend:
        console.print("(" + ", ".join(legend) + ")", highlight=False, soft_wrap=False)
    if out is not None:
        write_table(table, out)
        echo_written(out)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("remap")(remap)
    app.command("stats")(stats)
