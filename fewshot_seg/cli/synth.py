"""`fewshot synth dataset|log`: a synthetic multi-biome world with ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

from fewshot_seg.cli.common import echo_written, parse_size
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.configs import list_configs
from fewshot_seg.core.errors import FewshotError

app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode=None)

_BIOMES = "NAME|FILE.yaml"
# The shipped biomes, read from configs/biomes/ (no torch, no rendering code: --help stays fast).
_BIOME_HELP = (
    f"A biome of configs/biomes/ ({', '.join(list_configs('biomes'))}) or the path of a "
    'biome YAML file (docs/synth.md, "Biomes").'
)


@app.command("dataset")
def dataset(
    out: Path = typer.Argument(
        ..., metavar="OUT", help="Folder to create (dense/, dense6/, sparse/, sparse6/ inside)."
    ),
    biome: str = typer.Option(..., "--biome", metavar=_BIOMES, help=_BIOME_HELP),
    images: int = typer.Option(..., "--images", help="Number of rendered views."),
    seed: int = typer.Option(0, "--seed", help="Seed: the same seed gives the same files."),
    size: str = typer.Option("320x240", "--size", metavar="WxH", help="Image size."),
    sparse: bool = typer.Option(True, help="Also write the sparse coarse label folders."),
    workers: int = typer.Option(0, help="Processes for sparsify / remap (0 = every core)."),
    overwrite: bool = typer.Option(False, help="Replace an existing OUT."),
) -> None:
    """Render a synthetic biome into dense and sparse dataset folders."""
    from fewshot_seg.synth.dataset import DatasetOptions, write_synth_dataset

    options = DatasetOptions(size=parse_size(size, "--size"), sparse=sparse, workers=workers)
    with progress_bar(f"synth {biome}") as advance:
        written = write_synth_dataset(
            out,
            biome=biome,
            images=images,
            seed=seed,
            options=options,
            overwrite=overwrite,
            progress=advance,
        )
    echo_written(f"{out} ({', '.join(f'{k}: {v}' for k, v in written.items())} samples)")


@app.command("log")
def log(
    out: Path = typer.Argument(..., metavar="OUT", help="Log folder to create."),
    scenario: str = typer.Option(
        "drive",
        "--scenario",
        metavar="drive|popup|overhang|water|survey",
        help="What happens (survey: two popups in --biome, then a drive in --novel-biome, "
        "or in --biome without one).",
    ),
    biome: str = typer.Option(..., "--biome", metavar=_BIOMES, help=_BIOME_HELP),
    novel_biome: str | None = typer.Option(
        None,
        "--novel-biome",
        metavar=_BIOMES,
        help="survey only: the biome of its last segment (one the checkpoint never saw); "
        "default: --biome.",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed: the same seed gives the same files."),
    size: str = typer.Option("320x240", "--size", metavar="WxH", help="Camera image size."),
    rate: float = typer.Option(5.0, "--rate", help="Scans (and camera frames) per second."),
    azimuth_steps: int = typer.Option(900, help="LiDAR firings per revolution."),
    voxel_size: float = typer.Option(0.2, help="Ground-truth voxel edge (m)."),
    camera_pitch: float = typer.Option(
        6.0, "--camera-pitch", help="Downward pitch of the front camera (degrees)."
    ),
    labels: bool = typer.Option(
        False, "--labels", help="Also write each frame's ground truth as labels/front/<ns>.png."
    ),
    overwrite: bool = typer.Option(False, help="Replace an existing OUT."),
) -> None:
    """Simulate a drive (LiDAR, cameras, poses, semantics) as a log folder."""
    from fewshot_seg.synth.log import LogOptions, write_synth_log

    options = LogOptions(
        size=parse_size(size, "--size"),
        rate_hz=rate,
        azimuth_steps=azimuth_steps,
        voxel_size=voxel_size,
        camera_pitch_deg=camera_pitch,
        labels=labels,
    )
    if scenario == "survey":
        from fewshot_seg.synth.survey import write_survey_log

        with progress_bar("synth survey") as advance:
            meta = write_survey_log(
                out,
                seen_biome=biome,
                novel_biome=novel_biome,
                seed=seed,
                options=options,
                overwrite=overwrite,
                progress=advance,
            )
        echo_written(
            f"{out} ({meta['scans']} scans, {len(meta['segments'])} segments, "
            f"{len(meta['reverses'])} reverses, {len(meta['interventions'])} interventions)"
        )
        return
    if novel_biome is not None:
        raise FewshotError("--novel-biome", "only for --scenario survey")
    with progress_bar(f"synth {scenario}") as advance:
        meta = write_synth_log(
            out,
            scenario=scenario,
            biome=biome,
            seed=seed,
            options=options,
            overwrite=overwrite,
            progress=advance,
        )
    echo_written(
        f"{out} ({meta['scans']} scans, {meta['gt_voxels']['voxels']} ground-truth voxels)"
    )


@app.command("frames-to-dataset")
def frames_to_dataset(
    log: Path = typer.Argument(..., metavar="LOG", help="Log folder with labels/<camera>/."),
    out: Path = typer.Argument(..., metavar="OUT", help="Dataset folder to create."),
    frames: Path | None = typer.Option(
        None,
        "--frames",
        help="A fewshot select output folder (its selection.csv) or a CSV with stamp_ns; "
        "default: every frame.",
    ),
    camera: str | None = typer.Option(None, help="Log camera (default: the picks' or the first)."),
    dense: bool = typer.Option(False, "--dense", help="Keep every labelled pixel (a test set)."),
    split: str = typer.Option("train", "--split", help="Split of every sample (train|val|test)."),
    max_labeled: float = typer.Option(0.30, help="sparsify: labelled share of each image."),
    margin: int = typer.Option(2, help="sparsify: px kept clear of class boundaries."),
    seed: int = typer.Option(0, "--seed", help="sparsify: seed of the brush placement."),
    workers: int = typer.Option(0, help="Processes for sparsify / remap (0 = every core)."),
    overwrite: bool = typer.Option(False, help="Replace an existing OUT."),
) -> None:
    """Label picked frames of a log from its camera labels, as `fewshot sparsify` would."""
    from fewshot_seg.formats.selection_folder import read_frame_list
    from fewshot_seg.labels.sparsify import SparsifyOptions
    from fewshot_seg.synth.labeller import frames_to_dataset

    picked = read_frame_list(frames) if frames is not None else None
    stamps = None if picked is None else picked.stamps
    camera = camera or (None if picked is None else picked.camera)
    rules = SparsifyOptions(max_labeled=max_labeled, margin=margin, seed=seed, workers=workers)
    written = frames_to_dataset(
        log,
        out,
        stamps=stamps,
        camera=camera,
        dense=dense,
        split=split,
        sparsify=rules,
        overwrite=overwrite,
    )
    labels = "dense" if dense else f"sparse, at most {max_labeled:.0%} of each image"
    echo_written(f"{out} ({written} frames, {labels})")
