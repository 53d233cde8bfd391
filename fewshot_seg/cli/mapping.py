"""`fewshot map`, `fewshot convert-log`, `fewshot map-eval`: robot logs into semantic voxel maps."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from fewshot_seg.cli import fleet as fleet_cli
from fewshot_seg.cli.common import echo_written, parse_size, refine_option
from fewshot_seg.cli.progress import progress_bar
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    from fewshot_seg.mapping.build_map import MapSummary

convert_app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode=None)


def map_log(
    logs: list[Path] = typer.Argument(
        None,
        metavar="LOG...",
        help="Log folder (log.yaml, poses.csv, lidar/, camera/); several, or a quoted glob, "
        "map a fleet: one map folder per log in --out.",
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Map folder to write (a fleet: the folder of the maps)."
    ),
    voxel_size: float = typer.Option(0.2, help="Voxel edge (m)."),
    fusion: str = typer.Option(
        "range",
        metavar="range|bayes|vote|average",
        help="Semantic fusion: the paper's range-based fusion or a baseline.",
    ),
    checkpoint: Path | None = typer.Option(
        None,
        help="Segment the camera images with this model (used even when the log has "
        "semantics/, unless --semantics log).",
    ),
    semantics: str = typer.Option(
        "auto",
        metavar="auto|log|model",
        help="Class probabilities from the model (auto: when --checkpoint is given) or the "
        "log's semantics/.",
    ),
    scale: str | None = typer.Option(
        None,
        metavar="WxH",
        help="Resize the images to WxH for --checkpoint [default: the size the checkpoint "
        "was validated at, else their own] (as eval / predict).",
    ),
    refine: str = typer.Option(
        "none",
        metavar="none|guided",
        help="--checkpoint's probabilities as they are, or guided-filtered by the image "
        "(as eval --refine; docs/evaluation.md, Refinement).",
    ),
    window: float = typer.Option(
        100.0, help="Voxels farther than this from the vehicle (m) are flushed to disk."
    ),
    max_dt: float = typer.Option(0.05, help="Largest scan-to-image time gap (s)."),
    semantic_range: float | None = typer.Option(
        None,
        help="Points farther than this from the vehicle (m) add geometry but no class "
        "(default: no limit).",
    ),
    occlusion: bool = typer.Option(
        True,
        help="A point that a nearer point of its scan hides from a camera takes no class "
        "from it (docs/mapping.md).",
    ),
    surface_height: float = typer.Option(
        0.3,
        help="A LiDAR return more than this (m) above the terrain under its scan (a slope "
        "of up to 30° from the lowest returns around it) takes no surface class of the "
        "ontology (ground, water: docs/mapping.md); 0: off.",
    ),
    device: str | None = typer.Option(None, help="Torch device for --checkpoint."),
    rerun: Path | None = typer.Option(
        None, help="Also write a Rerun recording (FILE.rrd) of the map (needs rerun-sdk)."
    ),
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
    """Fuse a robot log into a semantic voxel map (or each log of a fleet into its own).

    The paper's range-based fusion (the closest measurement wins) or a baseline.
    """
    from fewshot_seg.evaluate.inference import ScaleChoice, choose_scale
    from fewshot_seg.mapping.build_map import MapOptions, build_map

    if status is not None:
        fleet_cli.print_status(status)
        return
    if not logs:
        raise FewshotError("LOG", "missing: a log folder (or several)")
    if out is None:
        raise FewshotError("--out", "missing: the map folder to write")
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

    size = parse_size(scale, "--scale")
    # The checkpoint's validation size by default, only when its images are segmented
    # (--semantics log refuses a checkpoint itself, --scale without one is refused).
    choice = ScaleChoice(size, "--scale")
    if size is None and checkpoint is not None and semantics != "log":
        choice = choose_scale(checkpoint, None)
    options = MapOptions(
        voxel_size=voxel_size,
        fusion=fusion,
        window=window,
        max_dt=max_dt,
        checkpoint=checkpoint,
        semantics=semantics,
        scale=choice.scale,
        refine=refine_option(refine),
        semantic_range=semantic_range,
        occlusion=occlusion,
        surface_height=surface_height or None,
        device=device,
        rerun=rerun,
    )
    if fleet_cli.is_fleet(logs, launch):
        if rerun is not None:
            raise FewshotError("--rerun", "writes one recording: map one log with it")
        fleet_cli.run_fleet_command(
            "map",
            logs,
            out,
            build_map,
            (options,),
            launch,
            overwrite=overwrite,
            record={"voxel_size": voxel_size, "fusion": fusion, "window": window},
        )
        return
    log = logs[0]  # one log: not a fleet
    with _map_progress(choice.notice(checkpoint)) as report:
        summary = build_map(log, out, options, overwrite=overwrite, progress=report)
    source = {"log": "the log's semantics/", "model": f"the model {checkpoint}", None: "none"}
    if summary.semantics == "model":
        source["model"] += f" at {choice.text}"
    echo_written(
        f"{out} ({summary.voxels} voxels, {summary.semantic_voxels} with semantics from "
        f"{source[summary.semantics]}, {summary.scans_fused} scans, "
        f"{map_rate_text(summary.scans_fused, summary.wall_s, summary.log_duration_s)})"
    )


def real_time_text(factor: float) -> str:
    """``4.1x real time``; two significant digits below 1 (``0.057x``), never ``0.0x``."""
    return f"{factor:.1f}x real time" if factor >= 1 else f"{factor:.2g}x real time"


def map_rate_text(scans: int, wall_s: float, log_duration_s: float, share: float = 1.0) -> str:
    """The pace of a map: scans a second (or seconds a scan) and the real-time factor.

    The factor is that of the ``share`` of the log fused in ``wall_s``, for a log that spans
    some time: a log of one frame lasts none, and its factor would read 0.
    """
    from fewshot_seg.cli.progress import rate_text

    if scans == 0:
        return "no scan fused"
    text = rate_text(scans, wall_s, "scan")
    if log_duration_s > 0 and wall_s > 0:
        text += f", {real_time_text(log_duration_s * share / wall_s)}"
    return text


@contextlib.contextmanager
def _map_progress(
    notice: str | None = None,
) -> Iterator[Callable[[int, int, MapSummary], None]]:
    """The progress bar of `fewshot map`: scans/s (s/scan when slow), the real-time factor.

    ``build_map`` reports 0 scans done once the log is checked, so the bar (or, off a
    terminal, the plain lines) starts before the first scan, which with a model at full
    resolution may take minutes.
    """
    import time

    with progress_bar("map", notice=notice) as advance:
        start = time.perf_counter()

        def report(done: int, total: int, summary: MapSummary) -> None:
            wall = time.perf_counter() - start
            share = done / total if total else 0.0
            status = map_rate_text(done, wall, summary.log_duration_s, share) if done else ""
            advance(done, total, status)

        yield report


def map_eval(
    map_dir: Path = typer.Argument(..., metavar="MAP", help="Map folder from fewshot map."),
    log: Path = typer.Argument(
        ..., help="The log it was made from: a synthetic log, or one with lidar_labels/."
    ),
    out: Path = typer.Option(..., "--out", help="Folder for map_metrics.json / .md."),
    truth: str = typer.Option(
        "auto",
        metavar="auto|voxels|lidar-labels",
        help="The synthetic ground-truth voxels, or the log's labelled LiDAR scans "
        "(auto: the synthetic truth when the log has it).",
    ),
    compare: list[str] = typer.Option(
        [],
        metavar="FUSION[,FUSION...]",
        help="Fusion methods to rebuild and compare, repeated or comma-separated "
        "(default: the other of range / bayes).",
    ),
    no_compare: bool = typer.Option(False, "--no-compare", help="Score the given map only."),
    overwrite: bool = typer.Option(False, help="Replace an existing --out folder."),
) -> None:
    """Score a voxel map against a log's ground truth (synthetic voxels or LiDAR labels)."""
    from fewshot_seg.core.atomic import check_destination
    from fewshot_seg.mapping.fusion import FUSION_METHODS
    from fewshot_seg.mapping.map_eval import evaluate_map
    from fewshot_seg.mapping.map_eval_lidar import LidarScore, lidar_markdown
    from fewshot_seg.mapping.map_eval_report import refuse_eval_output_over_inputs, write_map_eval

    methods = [m.strip() for item in compare for m in item.split(",") if m.strip()]
    for method in methods:
        if method not in FUSION_METHODS:
            raise FewshotError("--compare", f"unknown fusion {method!r}")
    refuse_eval_output_over_inputs(out, map_dir, log)
    check_destination(out, overwrite=overwrite)
    chosen = () if no_compare else (tuple(dict.fromkeys(methods)) if methods else None)
    scores = evaluate_map(map_dir, log, compare=chosen, truth=truth)
    write_map_eval(scores, out, map_path=map_dir, log_path=log, overwrite=overwrite)
    if isinstance(scores[0], LidarScore):
        typer.echo(lidar_markdown(scores), nl=False)
    else:
        from fewshot_seg.mapping.map_eval_report import scores_markdown

        typer.echo(scores_markdown(scores), nl=False)
    echo_written(out)


@convert_app.command("bag")
def convert_bag(
    paths: list[Path] = typer.Argument(
        ..., metavar="BAG... DST", help="ROS 1 .bag / ROS 2 bag folders, then the log."
    ),
    topics: Path = typer.Option(
        ..., "--topics", help="YAML naming the topics (see configs/mapping/topics_example.yaml)."
    ),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Convert ROS 1 / ROS 2 bags (rosbags) into a log folder."""
    from fewshot_seg.core.errors import FewshotError
    from fewshot_seg.formats.logs.bag import convert_bags

    if len(paths) < 2:
        raise FewshotError("convert-log bag", "give one or more bags and then DST")
    summary = convert_bags(paths[:-1], paths[-1], topics, overwrite=overwrite)
    echo_written(f"{paths[-1]} ({summary})")


@convert_app.command("rellis")
def convert_rellis(
    seq: Path = typer.Argument(
        ...,
        help="A RELLIS-3D sequence folder (e.g. Rellis-3D/00000) or a single synchronised "
        "frame folder (<frame>.bin, frame<frame>-<stamp>.jpg, camera_info.txt, ...).",
    ),
    dst: Path = typer.Argument(..., help="Log folder to write."),
    labels_as_semantics: bool = typer.Option(
        False, help="Write the image labels (remapped to offroad6) as semantics/ (one-hot)."
    ),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Convert a RELLIS-3D sequence or frame into a log folder (with its point labels)."""
    from fewshot_seg.formats.logs.rellis import convert_rellis as convert

    count = convert(seq, dst, labels_as_semantics=labels_as_semantics, overwrite=overwrite)
    echo_written(f"{dst} ({count} scans)")


@convert_app.command("kitti")
def convert_kitti(
    seq: Path = typer.Argument(
        ..., help="A SemanticKITTI-style sequence folder (velodyne/, labels/, image_2/, ...)."
    ),
    dst: Path = typer.Argument(..., help="Log folder to write."),
    config: str = typer.Option(
        "kitti",
        help="YAML of what the format does not state: camera, ontology, lidar_labels "
        "(a name in configs/mapping/ or a path).",
    ),
    overwrite: bool = typer.Option(False, help="Replace an existing DST."),
) -> None:
    """Convert a SemanticKITTI-style sequence into a log folder (with its point labels)."""
    from fewshot_seg.formats.logs.kitti import convert_kitti as convert

    count = convert(seq, dst, config=config, overwrite=overwrite)
    echo_written(f"{dst} ({count} scans)")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``fewshot`` app."""
    app.command("map")(map_log)
    app.command("map-eval")(map_eval)
    app.add_typer(
        convert_app,
        name="convert-log",
        help="Convert ROS bags / RELLIS-3D / SemanticKITTI-style sequences into logs.",
    )
