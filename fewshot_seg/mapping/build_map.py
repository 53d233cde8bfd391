"""`fewshot map`: a log folder into a semantic voxel map folder.

The formats are those of ``docs/formats.md`` ("The robot log", "The semantic voxel map").

Per scan, in time order: the vehicle pose interpolated at the scan's stamp; the scan's valid
points moved to the world; per camera the nearest frame within ``max_dt``, whose pose is
interpolated at *its* stamp (so a moving vehicle projects correctly); each point takes the
probabilities of its pixel from the first camera (log.yaml order) that measures it; points
classed water are dropped (LiDAR water returns are reflections); the rest are fused. Voxels
farther than ``window`` m from the vehicle are flushed to Parquet tiles as the vehicle moves
and merged back at the end. Stereo points classed water are fitted with a plane and fused last.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_write_text, refuse_output_inside_inputs
from fewshot_seg.core.classes import class_index_or_absent
from fewshot_seg.core.errors import FewshotError, warn
from fewshot_seg.core.memory import keep_freed_memory
from fewshot_seg.core.ontology import Ontology, load_ontology
from fewshot_seg.evaluate.refine import GuidedRefinement
from fewshot_seg.formats import map_folder
from fewshot_seg.formats.logs.folder import LogFolder
from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.class_roles import WATER, keep_map_classes
from fewshot_seg.mapping.map_files import write_map_files
from fewshot_seg.mapping.projection import CameraProjector
from fewshot_seg.mapping.scans import prepared_scans
from fewshot_seg.mapping.semantics import ModelSemantics, PrecomputedSemantics
from fewshot_seg.mapping.stereo_water import fuse_water_plane, stereo_water_points
from fewshot_seg.mapping.terrain import SurfaceRule
from fewshot_seg.mapping.tiles import TileStore
from fewshot_seg.mapping.voxel_map import VoxelMap

#: Scans read and projected ahead of the one being fused, in a worker thread
#: (``mapping.scans.prepared_scans``; 0: in the loop itself, one thread).
LOOKAHEAD = 2


@dataclass(frozen=True)
class MapOptions:
    """Options of :func:`build_map` (the `fewshot map` flags).

    Attributes:
        voxel_size: voxel edge (m).
        fusion: ``range`` (the paper's) or a baseline: ``bayes``, ``vote``, ``average``.
        window: voxels farther than this from the vehicle (m) are flushed to disk; 0 = never.
        max_dt: largest gap (s) between a scan and the camera frame it uses.
        checkpoint: model checkpoint to segment the camera images with.
        semantics: where the class probabilities come from: ``auto`` (the model when a
            checkpoint is given, else the log's ``semantics/`` when it has one), ``log`` or
            ``model``. A choice that contradicts the other options is an error.
        scale: (width, height) the images are resized to for the model; None: the size the
            checkpoint was validated at, as ``fewshot map --checkpoint`` resizes them (as they
            are for a checkpoint that records none).
        water_threshold: RANSAC inlier distance (m) of the stereo water plane.
        semantic_range: points farther than this from the vehicle (m) add geometry but no
            class (None: no limit). A far object is a few pixels wide and its label is the
            least reliable one; Voxblox / Kimera-Semantics cap the ray length for the same
            reason. The range rule already prefers the closest view; this keeps the far
            views out of every rule, the Bayesian one included.
        occlusion: a point takes no class from a camera that cannot see it (a nearer point
            of the scan hides it: :func:`fewshot_seg.mapping.projection.visible`).
        surface_height: a LiDAR return more than this (m) above the terrain under the scan
            (what a slope of up to 30° from the lowest returns around it allows) takes none
            of the ontology's surface classes (ground, water): a boulder's face that the
            camera calls ground keeps its next most likely class
            (:mod:`fewshot_seg.mapping.terrain`); None: off.
        refine: the guided filter applied to the checkpoint's probabilities
            (:mod:`fewshot_seg.evaluate.refine`; ``fewshot map --refine guided``); None: the
            model's own.
        device: torch device for ``checkpoint`` (default: cuda when available).
        rerun: also write the map as a Rerun recording (``.rrd``) here (needs rerun-sdk).
    """

    voxel_size: float = 0.2
    fusion: str = "range"
    window: float = 100.0
    max_dt: float = 0.05
    checkpoint: Path | None = None
    semantics: str = "auto"
    scale: tuple[int, int] | None = None
    water_threshold: float = 0.05
    semantic_range: float | None = None
    occlusion: bool = True
    surface_height: float | None = 0.3
    refine: GuidedRefinement | None = None
    device: str | None = None
    rerun: Path | None = None


@dataclass
class MapSummary:
    """What :func:`build_map` did (also written into ``map.yaml``)."""

    voxels: int = 0
    semantic_voxels: int = 0
    semantics: str | None = None
    scans_fused: int = 0
    scans_without_pose: int = 0
    points_fused: int = 0
    points_dropped: int = 0
    water_points_dropped: int = 0
    off_map_points: int = 0
    surface_points_relabelled: int = 0
    per_lidar: dict[str, int] = field(default_factory=dict)
    camera_frames: int = 0
    stereo_frames: int = 0
    tiles: int = 0
    water_plane: dict | None = None
    wall_s: float = 0.0
    log_duration_s: float = 0.0
    peak_map_bytes: int = 0
    peak_map_voxels: int = 0

    @property
    def real_time_factor(self) -> float:
        """Log duration over wall time (inf when no time was measured)."""
        return self.log_duration_s / self.wall_s if self.wall_s > 0 else float("inf")


#: The choices of ``--semantics``.
SEMANTICS_SOURCES = ("auto", "log", "model")

#: Above this share of scans outside the pose track, `fewshot map` warns.
SKIPPED_SCANS_WARNING = 0.10


def semantics_source(log: LogFolder, options: MapOptions) -> str | None:
    """Where the map's class probabilities come from: ``log``, ``model`` or None (geometry).

    ``auto`` uses the model whenever a checkpoint is given (the user asked for it, even when
    the log has ``semantics/``), else the log's semantics when it has them.

    Raises:
        FewshotError: ``log`` with a checkpoint (it would be ignored) or without
            ``semantics/``; ``model`` without a checkpoint.
    """
    if options.semantics == "log":
        if options.checkpoint is not None:
            raise FewshotError(
                "--semantics",
                f"log conflicts with --checkpoint {options.checkpoint} (the model would be "
                "ignored): give one of them, or --semantics model",
            )
        if not log.has_semantics:
            raise FewshotError(log.root / "semantics", "no such folder (--semantics log)")
        return "log"
    if options.semantics == "model" or options.checkpoint is not None:
        if options.checkpoint is None:
            raise FewshotError("--semantics", "model needs --checkpoint CKPT")
        return "model"
    return "log" if log.has_semantics else None


def _check_pose_coverage(log: LogFolder) -> int:
    """Refuse a log whose scans all lie outside the pose track; warn when many do.

    Returns:
        the number of scans outside the track (they are skipped).
    """
    streams = [s.stamps for s in log.scans.values() if len(s)]
    if not streams:
        raise FewshotError(log.root / "lidar", "no scans (lidar/<name>/<stamp_ns>.bin)")
    scans = np.concatenate(streams)
    first, last = int(log.poses.stamps[0]), int(log.poses.stamps[-1])
    outside = int(((scans < first) | (scans > last)).sum())
    span = f"scans {int(scans.min())}..{int(scans.max())} ns, poses {first}..{last} ns"
    if outside == len(scans):
        hint = ""
        ratio = int(scans.min()) / max(last, 1)
        if ratio > 300:  # the scans' stamps are ~1e3, 1e6 or 1e9 times the poses'
            unit = {3: "microseconds", 6: "milliseconds", 9: "seconds"}[
                min((3, 6, 9), key=lambda e: abs(np.log10(ratio) - e))
            ]
            hint = f" (the pose stamps look like {unit}: poses.csv needs nanoseconds)"
        raise FewshotError(
            log.root / "poses.csv", f"no scan lies within the pose track: {span}{hint}"
        )
    if outside > SKIPPED_SCANS_WARNING * len(scans):
        warn(
            log.root / "poses.csv",
            f"{outside} of {len(scans)} scans ({100 * outside / len(scans):.0f}%) lie outside "
            f"the pose track and are skipped: {span}",
        )
    return outside


def _check_options(options: MapOptions) -> None:
    if not options.voxel_size > 0:
        raise FewshotError("--voxel-size", "must be a positive number of metres")
    if options.fusion not in fusion.FUSION_METHODS:
        raise FewshotError(
            "--fusion", f"unknown {options.fusion!r} (known: {', '.join(fusion.FUSION_METHODS)})"
        )
    if options.window < 0:
        raise FewshotError("--window", "must be >= 0 (0 = keep everything in memory)")
    if options.max_dt < 0:
        raise FewshotError("--max-dt", "must be >= 0")
    if options.semantic_range is not None and not options.semantic_range > 0:
        raise FewshotError("--semantic-range", "must be a positive number of metres")
    if options.surface_height is not None and not options.surface_height > 0:
        raise FewshotError("--surface-height", "must be a positive number of metres")
    if options.semantics not in SEMANTICS_SOURCES:
        raise FewshotError(
            "--semantics", f"unknown {options.semantics!r} (known: {', '.join(SEMANTICS_SOURCES)})"
        )
    if options.scale is not None and options.checkpoint is None:
        raise FewshotError("--scale", "resizes the images for --checkpoint: give a checkpoint")
    if options.refine is not None and options.checkpoint is None:
        raise FewshotError("--refine", "refines a model's probabilities: give a checkpoint")
    if options.rerun is not None:
        try:
            import rerun  # noqa: F401
        except ImportError:
            raise FewshotError("--rerun", "needs rerun-sdk (pip install rerun-sdk)") from None


def _semantic_source(
    log: LogFolder, options: MapOptions, chosen: str | None, num_classes: int
) -> PrecomputedSemantics | ModelSemantics | None:
    """The class-probability frames of the source :func:`semantics_source` chose."""
    max_dt_ns = int(round(options.max_dt * 1e9))
    if chosen == "log":
        return PrecomputedSemantics(log, num_classes, max_dt_ns)
    if chosen == "model":
        assert options.checkpoint is not None  # semantics_source chooses "model" only with one
        return ModelSemantics(
            log,
            options.checkpoint,
            num_classes,
            max_dt_ns,
            options.device,
            options.scale,
            options.refine,
        )
    return None


@dataclass
class _Build:
    """One map build's inputs and running state, shared by its steps."""

    log: LogFolder
    ontology: Ontology
    options: MapOptions
    source: PrecomputedSemantics | ModelSemantics | None
    summary: MapSummary
    vmap: VoxelMap
    #: The water class index (-1: the ontology has none, every LiDAR return is fused).
    water: int = -1
    projector: CameraProjector | None = None

    @property
    def num_classes(self) -> int:
        return len(self.ontology)

    def surface_rule(self) -> SurfaceRule | None:
        """The map's rule for returns above the terrain (None: off or no surface class)."""
        return SurfaceRule.of(
            self.ontology.surface_classes, self.options.surface_height, self.options.semantic_range
        )


def _open_build(log_path: str | os.PathLike[str], options: MapOptions) -> _Build:
    """Read and check the log and choose the semantics, before the map folder is created.

    Everything that can fail on bad input fails here.
    """
    log = LogFolder(log_path)
    ontology: Ontology = load_ontology(log.calibration.ontology)
    chosen = semantics_source(log, options)
    _check_pose_coverage(log)
    source = _semantic_source(log, options, chosen, len(ontology))
    summary = MapSummary(log_duration_s=log.duration_s(), semantics=chosen)
    summary.per_lidar = {name: 0 for name in log.calibration.lidars}
    return _Build(
        log,
        ontology,
        options,
        source,
        summary,
        VoxelMap(options.voxel_size, len(ontology), options.fusion),
        water=class_index_or_absent(ontology, WATER),
        projector=None
        if source is None
        else CameraProjector(log, source, len(ontology), occlusion=options.occlusion),
    )


def _fuse_scans(
    build: _Build,
    tiles: TileStore,
    progress: Callable[[int, int, MapSummary], None] | None,
    observer: Callable[[int, int, VoxelMap], None] | None,
) -> None:
    """Fuse every scan in time order, flushing far voxels to ``tiles`` as the vehicle moves."""
    log, options, summary, vmap = build.log, build.options, build.summary, build.vmap
    total = log.num_scans()
    last_check: np.ndarray | None = None
    if progress is not None:  # the log is checked: the work starts (the first scan may be slow)
        progress(0, total, summary)
    scans = prepared_scans(log, build.projector, lookahead=LOOKAHEAD, surface=build.surface_rule())
    for done, (scan, prepared) in enumerate(scans, start=1):
        if prepared is None:
            summary.scans_without_pose += 1
            continue
        world, dropped, probs, T_world_vehicle, relabelled = prepared
        summary.points_dropped += dropped
        summary.surface_points_relabelled += relabelled
        origin = T_world_vehicle[:3, 3]
        # LiDAR returns classed water are reflections: left out (water comes from stereo). A
        # LiDAR return is never sky: such points are hits without a class (map_classes).
        off_map = vmap.off_map
        skipped = vmap.integrate(
            world,
            origin,
            probs,
            skip_class=build.water,
            max_range=options.semantic_range,
            map_classes=build.ontology.map_classes,
        )
        summary.off_map_points += vmap.off_map - off_map
        summary.water_points_dropped += skipped
        summary.scans_fused += 1
        summary.points_fused += len(world) - skipped
        summary.per_lidar[scan.lidar] += 1
        if observer is not None:
            observer(done - 1, scan.stamp, vmap)
        if vmap.nbytes > summary.peak_map_bytes:
            summary.peak_map_bytes, summary.peak_map_voxels = vmap.nbytes, len(vmap)
        # Flush when the vehicle has moved a tenth of the window since the last check.
        if options.window > 0 and (
            last_check is None or np.linalg.norm(origin - last_check) > options.window / 10
        ):
            last_check = origin.copy()
            tiles.write(vmap.pop_far(origin, options.window))
        if progress is not None:
            progress(done, total, summary)


def _fuse_stereo_water(build: _Build) -> None:
    """Water voxels from the stereo points classed water (when the map has semantics)."""
    if build.projector is None or build.water < 0 or not build.log.stereo:
        return
    frames = stereo_water_points(
        build.log,
        build.projector,
        water=build.water,
        voxel_size=build.options.voxel_size,
        reach=build.options.semantic_range,
    )
    build.summary.stereo_frames += len(frames)
    # Water pixels' probabilities lose the share of classes a map cannot hold, as the LiDAR
    # points' do (their argmax is water: none loses its class).
    map_classes = build.ontology.map_classes
    frames = [(w, keep_map_classes(p, map_classes)[0], o, c) for w, p, o, c in frames]
    build.summary.water_plane = fuse_water_plane(
        build.vmap,
        frames,
        threshold=build.options.water_threshold,
        reach=build.options.semantic_range,
    )


def build_map(
    log_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: MapOptions = MapOptions(),
    *,
    overwrite: bool = False,
    progress: Callable[[int, int, MapSummary], None] | None = None,
    observer: Callable[[int, int, VoxelMap], None] | None = None,
) -> MapSummary:
    """Fuse a log folder into a semantic voxel map folder (``out``), written atomically.

    Args:
        log_path: the log folder (``docs/formats.md``, "The robot log").
        out: the map folder to write (``docs/formats.md``, "The semantic voxel map").
        options: voxel size, fusion rule, window, max_dt, checkpoint.
        overwrite: replace an existing ``out``.
        progress: called as ``progress(scans done, scans total, summary)`` once with 0
            before the first scan, then after each scan.
        observer: called as ``observer(scan index, stamp_ns, voxel map)`` after each scan is
            fused (before any window flush), to follow voxels over time (``map-eval``).

    Raises:
        FewshotError: bad input (missing / corrupt files, bad calibration, bad options).
    """
    _check_options(options)
    if options.checkpoint is not None:
        from fewshot_seg.evaluate.inference import choose_scale

        # The size the checkpoint was validated at unless given, as `fewshot map` resizes.
        options = replace(options, scale=choose_scale(options.checkpoint, options.scale).scale)
    keep_freed_memory()  # the scans' temporaries reuse the heap (core/memory.py)
    for output in (out, options.rerun):
        if output is not None:
            refuse_output_inside_inputs(output, [log_path, options.checkpoint])
    started = time.perf_counter()
    build = _open_build(log_path, options)
    summary = build.summary
    with atomic_directory(out, overwrite=overwrite) as tmp:
        tiles = TileStore(tmp / ".tiles", build.num_classes, options.fusion)
        _fuse_scans(build, tiles, progress, observer)
        _fuse_stereo_water(build)
        summary.tiles = len(tiles)
        state = tiles.merge(build.vmap.state())
        del build.vmap  # its voxels are in ``state`` now
        summary.voxels, summary.semantic_voxels = write_map_files(
            tmp,
            state,
            fusion_method=options.fusion,
            voxel_size=options.voxel_size,
            ontology=build.ontology,
            track=build.log.poses.translations,
            rerun=options.rerun,
        )
        summary.camera_frames = len(build.source.frames_used) if build.source is not None else 0
        summary.wall_s = time.perf_counter() - started
        atomic_write_text(
            tmp / "map.yaml",
            yaml.safe_dump(_map_yaml(build.log, build.ontology, options, summary), sort_keys=False),
        )
    return summary


def _map_yaml(log: LogFolder, ontology: Ontology, options: MapOptions, s: MapSummary) -> dict:
    return {
        "format": map_folder.FORMAT_VERSION,
        "voxel_size": options.voxel_size,
        "ontology": ontology.name,
        "classes": list(ontology.classes),
        "fusion": options.fusion,
        "window": options.window,
        "max_dt": options.max_dt,
        "log": str(Path(log.root).resolve()),
        # The log's folder or the checkpoint (map-eval rebuilds the map from this).
        "semantics": {"log": "semantics/", "model": str(options.checkpoint), None: None}[
            s.semantics
        ],
        "semantics_source": s.semantics,
        "scale": list(options.scale) if options.scale else None,
        "refine": asdict(options.refine) if options.refine else None,
        "semantic_range": options.semantic_range,
        "occlusion": options.occlusion,
        "surface_height": options.surface_height,
        "frames": {
            "scans_fused": s.scans_fused,
            "scans_without_pose": s.scans_without_pose,
            "per_lidar": s.per_lidar,
            "camera_frames": s.camera_frames,
            "stereo_frames": s.stereo_frames,
        },
        "points": {
            "fused": s.points_fused,
            "dropped_invalid": s.points_dropped,
            "dropped_water_lidar": s.water_points_dropped,
            "off_map_class": s.off_map_points,
            "surface_class_above_terrain": s.surface_points_relabelled,
        },
        "voxels": s.voxels,
        "semantic_voxels": s.semantic_voxels,
        "tiles_flushed": s.tiles,
        "water_plane": s.water_plane,
        "timing": {
            "wall_s": round(s.wall_s, 3),
            "log_duration_s": round(s.log_duration_s, 3),
            "real_time_factor": round(s.real_time_factor, 2),
        },
    }
