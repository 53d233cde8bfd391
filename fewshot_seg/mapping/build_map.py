"""`fewshot map`: a log folder into a semantic voxel map folder (DESIGN sections 8, 9).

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from fewshot_seg.core.atomic import atomic_directory, atomic_write_text, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError, warn
from fewshot_seg.core.geometry import (
    apply_transform,
    invert_transform,
    project_to_pixels,
    sample_semantics,
    scan_to_world,
)
from fewshot_seg.core.ontology import Ontology, load_ontology
from fewshot_seg.formats import map_folder
from fewshot_seg.formats.logs.folder import LogFolder, read_scan, read_stereo
from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.hashing import unpack_keys
from fewshot_seg.mapping.semantics import ModelSemantics, PrecomputedSemantics
from fewshot_seg.mapping.voxel_map import VoxelMap, VoxelState
from fewshot_seg.mapping.water import fit_plane_ransac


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
        scale: (width, height) the images are resized to for the model (None: as they are).
        water_threshold: RANSAC inlier distance (m) of the stereo water plane.
        semantic_range: points farther than this from the vehicle (m) add geometry but no
            class (None: no limit). A far object is a few pixels wide and its label is the
            least reliable one; Voxblox / Kimera-Semantics cap the ray length for the same
            reason. The range rule already prefers the closest view; this keeps the far
            views out of every rule, the Bayesian one included.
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
    if options.semantics not in SEMANTICS_SOURCES:
        raise FewshotError(
            "--semantics", f"unknown {options.semantics!r} (known: {', '.join(SEMANTICS_SOURCES)})"
        )
    if options.scale is not None and options.checkpoint is None:
        raise FewshotError("--scale", "resizes the images for --checkpoint: give a checkpoint")
    if options.rerun is not None:
        try:
            import rerun  # noqa: F401
        except ImportError:
            raise FewshotError("--rerun", "needs rerun-sdk (pip install rerun-sdk)") from None


class _Projector:
    """Class probabilities for world points from the cameras' semantic frames."""

    def __init__(self, log: LogFolder, source, num_classes: int) -> None:
        self.log = log
        self.source = source
        self.num_classes = num_classes
        self.cameras = [c for c in log.calibration.cameras.values() if c.name in source.cameras()]

    def camera_world_pose(self, camera, stamp: int, fallback: np.ndarray) -> np.ndarray:
        poses = self.log.poses
        T_world_vehicle = poses.at(stamp) if poses.covers(stamp) else fallback
        return T_world_vehicle @ camera.T_vehicle_camera

    def probabilities(self, world: np.ndarray, stamp: int, T_world_vehicle: np.ndarray):
        """(N, C) float32 probabilities of (N, 3) world points at scan time ``stamp``."""
        probs = np.full((len(world), self.num_classes), np.nan, dtype=np.float32)
        frames = [(c, self.source.nearest(c.name, stamp)) for c in self.cameras]
        frames = [(c, s) for c, s in frames if s is not None]
        self.source.prefetch([(c.name, s) for c, s in frames])
        measured = np.zeros(len(world), dtype=np.bool_)
        for camera, frame_stamp in frames:
            sem = self.source.get(camera.name, frame_stamp)
            T_camera_world = invert_transform(
                self.camera_world_pose(camera, frame_stamp, T_world_vehicle)
            )
            index, rows, cols = project_to_pixels(
                world, T_camera_world, camera, (sem.shape[2], sem.shape[1]), skip=measured
            )
            if len(index) == 0:
                continue
            # NaN semantics are no measurement: another camera may still measure the point.
            sample_semantics(sem, index, rows, cols, probs, measured)
            if measured.all():
                break
        return probs


def _write_tile(state: VoxelState, path: Path) -> None:
    columns = {"key": state.keys, "hits": state.hits, "range": state.range}
    for c in range(state.conf.shape[1]):
        columns[f"c{c}"] = state.conf[:, c]
    if state.count is not None:
        columns["count"] = state.count
    pq.write_table(pa.table(columns), path, compression="lz4")


def _read_tile(path: Path, num_classes: int, method: str) -> VoxelState:
    table = pq.read_table(path)
    conf = np.stack([table[f"c{c}"].to_numpy() for c in range(num_classes)], axis=1)
    count = table["count"].to_numpy() if method == "average" else None
    return VoxelState(
        table["key"].to_numpy(),
        table["hits"].to_numpy(),
        table["range"].to_numpy(),
        conf.astype(fusion.conf_dtype(method)),
        count,
    )


def _water_points(
    log, projector, water: int, voxel_size: float, summary, reach: float | None = None
) -> list[tuple]:
    """Stereo points classed water: a list of (world points (M, 3), probs, vehicle origin).

    Each frame keeps one point per voxel (the first), so memory grows with the water's area,
    not with the number of stereo frames times their resolution. With ``reach`` (m, the
    map's ``semantic_range``) only the points that near the vehicle are kept: a stereo water
    point exists only for its class.
    """
    out = []
    for name, stream in log.stereo.items():
        camera = log.calibration.cameras[name]
        if camera not in projector.cameras:
            continue
        for stamp in stream.stamps:
            stamp = int(stamp)
            if not log.poses.covers(stamp):
                continue
            frame = projector.source.nearest(name, stamp)
            if frame is None:
                continue
            points = read_stereo(stream.files[stamp])
            points = points[np.isfinite(points).all(axis=1) & (points[:, 2] > 0)]
            sem = projector.source.get(name, frame)
            # Stereo points are in the camera's own frame: project with the identity.
            inside, rows, cols = project_to_pixels(
                points, np.eye(4), camera, (sem.shape[2], sem.shape[1])
            )
            probs = sem[:, rows, cols].T.astype(np.float32)
            valid = np.isfinite(probs).all(axis=1)
            is_water = valid & (np.argmax(np.nan_to_num(probs, nan=-1), axis=1) == water)
            if not is_water.any():
                continue
            T_world_vehicle = log.poses.at(stamp)
            world = apply_transform(
                T_world_vehicle @ camera.T_vehicle_camera, points[inside[is_water]]
            )
            near = np.ones(len(world), bool)
            if reach is not None:
                offset = world - T_world_vehicle[:3, 3]
                near = np.einsum("ij,ij->i", offset, offset) <= reach * reach
                if not near.any():
                    continue
            world, water_probs = world[near], probs[is_water][near]
            _, first = np.unique(
                np.floor(world / voxel_size).astype(np.int64), axis=0, return_index=True
            )
            out.append((world[first], water_probs[first], T_world_vehicle[:3, 3]))
            summary.stereo_frames += 1
    return out


def build_map(
    log_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: MapOptions = MapOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int, MapSummary], None] | None = None,
    observer: Callable[[int, int, VoxelMap], None] | None = None,
) -> MapSummary:
    """Fuse a log folder into a semantic voxel map folder (``out``), written atomically.

    Args:
        log_path: the log folder (DESIGN section 8).
        out: the map folder to write (DESIGN section 9).
        options: voxel size, fusion rule, window, max_dt, checkpoint.
        overwrite: replace an existing ``out``.
        progress: called as ``progress(scans done, scans total, summary)`` after each scan.
        observer: called as ``observer(scan index, stamp_ns, voxel map)`` after each scan is
            fused (before any window flush), to follow voxels over time (``map-eval``).

    Raises:
        FewshotError: bad input (missing / corrupt files, bad calibration, bad options).
    """
    _check_options(options)
    for output in (out, options.rerun):
        if output is not None:
            refuse_output_inside_inputs(output, [log_path, options.checkpoint])
    started = time.perf_counter()
    log = LogFolder(log_path)
    ontology: Ontology = load_ontology(log.calibration.ontology)
    num_classes = len(ontology)
    max_dt_ns = int(round(options.max_dt * 1e9))
    chosen = semantics_source(log, options)
    _check_pose_coverage(log)
    if chosen == "log":
        source = PrecomputedSemantics(log, num_classes, max_dt_ns)
    elif chosen == "model":
        source = ModelSemantics(
            log, options.checkpoint, num_classes, max_dt_ns, options.device, options.scale
        )
    else:
        source = None
    projector = _Projector(log, source, num_classes) if source is not None else None
    water = ontology.classes.index("water") if "water" in ontology.classes else -1
    summary = MapSummary(log_duration_s=log.duration_s(), semantics=chosen)
    summary.per_lidar = {name: 0 for name in log.calibration.lidars}
    vmap = VoxelMap(options.voxel_size, num_classes, options.fusion)
    total = log.num_scans()
    with atomic_directory(out, overwrite=overwrite) as tmp:
        tile_dir = tmp / ".tiles"
        tile_dir.mkdir()
        tiles: list[Path] = []
        last_check: np.ndarray | None = None
        for done, scan in enumerate(log.iter_scans(), start=1):
            if not log.poses.covers(scan.stamp):
                summary.scans_without_pose += 1
                continue
            scan_points = read_scan(scan.path)
            T_world_vehicle = log.poses.at(scan.stamp)
            world = scan_to_world(scan_points, T_world_vehicle @ log.calibration.lidars[scan.lidar])
            summary.points_dropped += len(scan_points) - len(world)
            probs = None
            if projector is not None:
                probs = projector.probabilities(world, scan.stamp, T_world_vehicle)
            origin = T_world_vehicle[:3, 3]
            # LiDAR returns classed water are reflections: left out (water comes from stereo).
            skipped = vmap.integrate(
                world, origin, probs, skip_class=water, max_range=options.semantic_range
            )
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
                popped = vmap.pop_far(origin, options.window)
                if len(popped):
                    tiles.append(tile_dir / f"tile_{len(tiles):05d}.parquet")
                    _write_tile(popped, tiles[-1])
            if progress is not None:
                progress(done, total, summary)
        plane = None
        if projector is not None and water >= 0 and log.stereo:
            frames = _water_points(
                log, projector, water, options.voxel_size, summary, options.semantic_range
            )
            if frames:
                fit = fit_plane_ransac(
                    np.concatenate([f[0] for f in frames]), threshold=options.water_threshold
                )
                if fit is not None:
                    plane, inliers = fit
                    offset = 0
                    for world, probs, origin in frames:
                        keep = inliers[offset : offset + len(world)]
                        offset += len(world)
                        vmap.integrate(plane.project(world[keep]), origin, probs[keep])
                    summary.water_plane = {
                        "normal": [float(v) for v in plane.normal],
                        "offset": float(plane.offset),
                        "inliers": int(inliers.sum()),
                        "points": int(len(inliers)),
                    }
        states = [vmap.state()] + [_read_tile(t, num_classes, options.fusion) for t in tiles]
        summary.tiles = len(tiles)
        keys, hits, rng, conf, _ = fusion.merge_states(
            options.fusion,
            np.concatenate([s.keys for s in states]),
            np.concatenate([s.hits for s in states]),
            np.concatenate([s.range for s in states]),
            np.concatenate([s.conf for s in states]),
            np.concatenate([s.count for s in states]) if options.fusion == "average" else None,
        )
        del states, vmap
        for t in tiles:
            t.unlink()
        tile_dir.rmdir()
        probs, cls, rng = fusion.finalize(options.fusion, rng, conf)
        index = unpack_keys(keys)
        map_folder.write_parquet(
            map_folder.voxel_table(index, hits, rng, cls, probs, options.voxel_size, ontology),
            tmp / "voxels.parquet",
        )
        centres = (index + 0.5) * options.voxel_size
        map_folder.write_ply(tmp / "map.ply", centres, cls, ontology)
        map_folder.write_bev(
            tmp / "bev.png", index, cls, ontology, options.voxel_size, log.poses.translations
        )
        if options.rerun is not None:
            map_folder.write_rerun(options.rerun, centres, cls, ontology, options.voxel_size)
        summary.voxels = len(keys)
        summary.semantic_voxels = int((cls >= 0).sum())
        summary.camera_frames = len(source.frames_used) if source is not None else 0
        summary.wall_s = time.perf_counter() - started
        atomic_write_text(
            tmp / "map.yaml",
            yaml.safe_dump(_map_yaml(log, ontology, options, summary), sort_keys=False),
        )
    return summary


def _map_yaml(log: LogFolder, ontology: Ontology, options: MapOptions, s: MapSummary) -> dict:
    return {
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
        "semantic_range": options.semantic_range,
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
