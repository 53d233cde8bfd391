"""`fewshot map-eval --truth lidar-labels`: a voxel map scored against labelled LiDAR scans.

Real off-road datasets (RELLIS-3D, SemanticKITTI-style sets) label their scans point by
point; a log keeps those labels in ``lidar_labels/`` (see
:mod:`fewshot_seg.formats.logs.point_labels`). The map is built from the *camera*
semantics, so the LiDAR labels are an independent ground truth:

- **truth of a voxel**: the majority remapped label of the labelled points that fall in it
  over the whole log (points placed exactly as ``fewshot map`` places them: the pose
  interpolated at the scan's stamp, no-returns dropped). Ties go to the lowest class index;
  points whose id the remap ignores (RELLIS void, dirt) are unlabelled and do not vote.
- **water**: LiDAR returns from water are reflections that the map leaves out by design, so
  labelled points whose *camera* class (the argmax of the probabilities the map would give
  them) is water are left out of the truth and of every score, and counted.
- **voxel IoU** per class and mIoU (percent) over the truth voxels that the map holds with a
  class; ``coverage`` is the share of truth voxels that got a class.
- **point agreement**: each labelled point against its voxel's class in the map, over the
  points whose voxel has a class (the figure that compares across voxel sizes); broken down
  by the point's range from the vehicle when it was measured (its only observation) and by
  its voxel's distance to a voxel of another class in the truth (Chebyshev, in voxels:
  1 = touching, bleeding across a class boundary shows there).

Memory is bounded by the map's size, not the log's length: labelled points are counted by
(voxel, label, range band) while the log is read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fewshot_seg.core.classes import class_index_or_absent
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import scan_to_world
from fewshot_seg.core.iou import label_iou
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology, load_ontology
from fewshot_seg.formats.logs.folder import LogFolder, read_scan
from fewshot_seg.formats.logs.point_labels import label_remap, read_point_labels
from fewshot_seg.mapping.class_roles import WATER
from fewshot_seg.mapping.hashing import pack_keys, unpack_keys
from fewshot_seg.mapping.map_voxels import classes_at, rebuild_map, recorded_refinement
from fewshot_seg.mapping.projection import CameraProjector
from fewshot_seg.mapping.semantics import ModelSemantics, PrecomputedSemantics
from fewshot_seg.mapping.terrain import SurfaceRule

#: Range bands (m from the vehicle origin at the scan): lower edge, name.
RANGE_BANDS = ((0.0, "0-10"), (10.0, "10-20"), (20.0, "20-40"), (40.0, "40+"))
#: Distance to a voxel of another truth class (Chebyshev, voxels): lower edge, name.
BOUNDARY_BANDS = ((1, "1"), (2, "2"), (3, "3-4"), (5, "5+"))
#: Aggregated rows kept before they are merged (bounded memory on long logs).
_MERGE_ROWS = 4_000_000


@dataclass
class LabelledPoints:
    """The labelled points of a log, counted by (voxel key, label, range band).

    Attributes:
        table: columns ``key`` int64 (packed voxel index), ``label`` uint8 (class index of
            the map's ontology), ``band`` uint8 (index into :data:`RANGE_BANDS`), ``count``
            int64; one row per distinct triple.
        labelled: labelled points read (water-camera points included).
        unlabelled: points whose id the remap ignores.
        water_excluded: labelled points left out because their camera class is water.
        scans: scans with a label file, scored.
        scans_without_pose: scans with a label file outside the pose track (not scored, as
            the map does not fuse them).
    """

    table: pd.DataFrame
    labelled: int = 0
    unlabelled: int = 0
    water_excluded: int = 0
    scans: int = 0
    scans_without_pose: int = 0


@dataclass
class LidarScore:
    """The scores of one map (one fusion method) against the labelled LiDAR points."""

    method: str
    iou: dict[str, float | None]
    miou: float | None
    coverage: float
    point_agreement: float | None
    points_compared: int
    water_points_excluded: int
    truth_voxels: int
    labelled_points: int
    unlabelled_points: int
    labelled_scans: int
    labelled_scans_without_pose: int
    by_range: dict[str, dict[str, Any]] = field(default_factory=dict)
    by_boundary_distance: dict[str, dict[str, Any]] = field(default_factory=dict)
    truth: str = "lidar-labels"


def semantics_source(
    log: LogFolder, meta: dict[str, Any], num_classes: int
) -> PrecomputedSemantics | ModelSemantics | None:
    """The camera semantics a map was built from (its ``map.yaml``), opened on ``log``.

    The log's ``semantics/``, the checkpoint it names, or None.
    """
    semantics = meta.get("semantics")
    max_dt_ns = int(round(float(meta.get("max_dt", 0.05)) * 1e9))
    if semantics in (None, ""):
        return None
    if semantics == "semantics/":
        return PrecomputedSemantics(log, num_classes, max_dt_ns)
    scale = meta.get("scale")  # the model's input size, as the map was made (map.yaml)
    size = (int(scale[0]), int(scale[1])) if scale else None
    refine = recorded_refinement(meta)  # the guided filter the map's probabilities went through
    return ModelSemantics(
        log, Path(str(semantics)), num_classes, max_dt_ns, scale=size, refine=refine
    )


def _valid_rows(scan: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows :func:`scan_to_world` keeps (finite, not a no-return)."""
    xyz = scan[:, :3]
    return np.isfinite(xyz).all(axis=1) & (xyz != 0).any(axis=1)


def _merge(parts: list[pd.DataFrame]) -> pd.DataFrame:
    table = pd.concat(parts, ignore_index=True)
    return table.groupby(["key", "label", "band"], as_index=False, sort=False)[["count"]].sum()


def collect_points(
    log: LogFolder,
    *,
    voxel_size: float,
    ontology: Ontology,
    source: PrecomputedSemantics | ModelSemantics | None,
    occlusion: bool = False,
    surface: SurfaceRule | None = None,
) -> LabelledPoints:
    """Read every labelled scan of ``log`` and count its points by voxel, label and band.

    Args:
        log: the :class:`~fewshot_seg.formats.logs.LogFolder`.
        voxel_size: the map's voxel edge (m).
        ontology: the map's ontology (the labels are remapped to it).
        source: the camera semantics the map was built from (to find water points), or None.
        occlusion: the map's occlusion test (a point a camera cannot see has no camera
            class there).
        surface: the map's rule for returns above the terrain (None: the map had none).

    Raises:
        FewshotError: no labelled scans, a label file whose count differs from its scan's,
            an id in no row of the remap, labels whose ontology is not named.
    """
    where = log.root / "log.yaml"
    if not log.lidar_labels:
        raise FewshotError(
            log.root / "lidar_labels",
            "no labelled scans: --truth lidar-labels needs lidar_labels/<lidar>/<stamp>.label",
        )
    for lidar, label_files in log.lidar_labels.items():
        orphans = np.setdiff1d(label_files.stamps, log.scans[lidar].stamps)
        if len(orphans):
            raise FewshotError(
                label_files.files[int(orphans[0])], f"no scan of lidar {lidar} with this stamp"
            )
    # LogFolder refuses a lidar_labels/ folder that log.yaml names no ontology for.
    assert log.calibration.lidar_labels is not None
    remap = label_remap(log.calibration.lidar_labels, ontology, where=where)
    water = class_index_or_absent(ontology, WATER)
    projector = (
        None if source is None else CameraProjector(log, source, len(ontology), occlusion=occlusion)
    )
    edges = np.array([band[0] for band in RANGE_BANDS[1:]])
    inv_size = 1.0 / voxel_size
    out = LabelledPoints(pd.DataFrame())
    parts: list[pd.DataFrame] = []
    rows = 0
    # The map's terrain has every scan, labelled or not: so must the surface rule's here.
    every_scan = surface is not None and projector is not None and water >= 0
    for scan_ref in log.iter_scans():
        stream = log.lidar_labels.get(scan_ref.lidar)
        labelled_scan = stream is not None and scan_ref.stamp in stream.files
        if not labelled_scan and not every_scan:
            continue
        if not log.poses.covers(scan_ref.stamp):
            out.scans_without_pose += int(labelled_scan)  # the map skips it too
            continue
        scan = read_scan(scan_ref.path)
        T_world_vehicle = log.poses.at(scan_ref.stamp)
        world = scan_to_world(scan, T_world_vehicle @ log.calibration.lidars[scan_ref.lidar])
        if not labelled_scan:
            assert surface is not None
            surface.observe(world, T_world_vehicle[:3, 3])
            continue
        assert stream is not None
        path = stream.files[scan_ref.stamp]
        labels = remap.apply(read_point_labels(path, len(scan)), path)
        out.scans += 1
        labels = labels[_valid_rows(scan)]
        labelled = labels != IGNORE_INDEX
        out.unlabelled += int((~labelled).sum())
        out.labelled += int(labelled.sum())
        keep = labelled
        if projector is not None and water >= 0:
            probs = projector.probabilities(world, scan_ref.stamp, T_world_vehicle)
            if surface is not None:
                surface.apply(probs, world, T_world_vehicle[:3, 3])
            finite = np.isfinite(probs).all(axis=1)
            camera_water = finite & (np.argmax(np.nan_to_num(probs, nan=-1.0), axis=1) == water)
            out.water_excluded += int((camera_water & labelled).sum())
            keep = labelled & ~camera_water
        points = world[keep]
        distance = np.linalg.norm(points - T_world_vehicle[:3, 3], axis=1)
        # floor(world * (1 / size)), as the map's voxel key is computed.
        keys = pack_keys(np.floor(points * inv_size).astype(np.int64))
        part = pd.DataFrame(
            {
                "key": keys,
                "label": labels[keep],
                "band": np.searchsorted(edges, distance, side="right").astype(np.uint8),
                "count": np.ones(len(keys), dtype=np.int64),
            }
        )
        parts.append(_merge([part]))
        rows += len(parts[-1])
        if rows > _MERGE_ROWS:
            parts = [_merge(parts)]
            rows = len(parts[0])
    if out.scans == 0:
        raise FewshotError(
            log.root / "lidar_labels", "no label file has a scan of the same stamp with a pose"
        )
    out.table = _merge(parts) if parts else pd.DataFrame(columns=["key", "label", "band", "count"])
    return out


def truth_voxels(points: LabelledPoints) -> tuple[np.ndarray, np.ndarray]:
    """Majority label per voxel (ties: the lowest class index).

    Returns:
        ``(keys, classes)``: (V,) int64 sorted voxel keys and (V,) int64 classes.
    """
    votes = points.table.groupby(["key", "label"], as_index=False)[["count"]].sum()
    votes = votes.sort_values(["key", "count", "label"], ascending=[True, False, True])
    best = votes.drop_duplicates("key", keep="first")
    return best["key"].to_numpy(np.int64), best["label"].to_numpy(np.int64)


def boundary_distance(keys: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Distance from each truth voxel to the nearest truth voxel of another class.

    Returns:
        (V,) int64 Chebyshev distance (voxels), capped at the last band's edge (also where
        there is none).
    """
    from scipy.spatial import cKDTree

    cap = BOUNDARY_BANDS[-1][0]
    index = unpack_keys(keys).astype(np.float64)
    out = np.full(len(keys), cap, dtype=np.int64)
    for c in np.unique(classes):
        mine, others = classes == c, classes != c
        if not others.any():
            continue
        dist, _ = cKDTree(index[others]).query(
            index[mine], k=1, p=np.inf, distance_upper_bound=cap - 0.5
        )
        out[mine] = np.where(np.isfinite(dist), np.round(dist), cap).astype(np.int64)
    return out


def _band_index(values: np.ndarray, bands: Sequence[tuple[float, str]]) -> np.ndarray:
    return np.searchsorted(np.array([b[0] for b in bands[1:]]), values, side="right")


def _agreement(agree: np.ndarray, weight: np.ndarray) -> float | None:
    total = int(weight.sum())
    return round(float((agree * weight).sum() / total), 5) if total else None


def score_lidar(
    method: str,
    map_voxels: pd.DataFrame,
    points: LabelledPoints,
    *,
    truth: tuple[np.ndarray, np.ndarray, np.ndarray],
    classes: tuple[str, ...],
) -> LidarScore:
    """Score one map (``ix, iy, iz, class`` columns) against the labelled points.

    Args:
        method: the map's fusion rule (the score's name).
        map_voxels: the map's voxel table.
        points: the log's labelled points (:func:`collect_points`).
        truth: ``(keys, classes, boundary distance)`` of the truth voxels.
        classes: the ontology's class names.
    """
    t_keys, t_class, t_dist = truth
    classed = map_voxels[map_voxels["class"] >= 0]
    m_index = classed[["ix", "iy", "iz"]].to_numpy(np.int64)
    m_class = classed["class"].to_numpy(np.int64)
    pred = classes_at(m_index, m_class, unpack_keys(t_keys)).astype(np.int64)
    observed = pred >= 0
    iou, _ = label_iou(pred[observed], t_class[observed], len(classes))
    valid = ~np.isnan(iou)
    table = points.table
    g_keys = table["key"].to_numpy(np.int64)
    g_label = table["label"].to_numpy(np.int64)
    g_band = table["band"].to_numpy(np.int64)
    g_count = table["count"].to_numpy(np.int64)
    g_class = classes_at(m_index, m_class, unpack_keys(g_keys)).astype(np.int64)
    compared = np.where(g_class >= 0, g_count, 0)
    agree = g_class == g_label
    # Every group's voxel is a truth voxel (its points voted there).
    g_dist = t_dist[np.searchsorted(t_keys, g_keys)]
    g_dist_band = _band_index(g_dist, BOUNDARY_BANDS)

    def bands(band_of: np.ndarray, names: Sequence[tuple[float, str]]) -> dict[str, dict[str, Any]]:
        return {
            name: {
                "point_agreement": _agreement(agree[band_of == i], compared[band_of == i]),
                "points": int(compared[band_of == i].sum()),
            }
            for i, (_, name) in enumerate(names)
        }

    return LidarScore(
        method=method,
        iou={
            n: (None if np.isnan(v) else round(float(v), 3))
            for n, v in zip(classes, iou, strict=True)
        },
        miou=round(float(iou[valid].mean()), 3) if valid.any() else None,
        coverage=round(float(observed.mean()), 4) if len(pred) else 0.0,
        point_agreement=_agreement(agree, compared),
        points_compared=int(compared.sum()),
        water_points_excluded=points.water_excluded,
        truth_voxels=int(len(t_keys)),
        labelled_points=points.labelled,
        unlabelled_points=points.unlabelled,
        labelled_scans=points.scans,
        labelled_scans_without_pose=points.scans_without_pose,
        by_range=bands(g_band, RANGE_BANDS),
        by_boundary_distance=bands(g_dist_band, BOUNDARY_BANDS),
    )


def evaluate_lidar(
    map_path: Path,
    log_path: Path,
    *,
    meta: dict[str, Any],
    map_voxels: pd.DataFrame,
    ontology: Ontology,
    compare: tuple[str, ...],
) -> list[LidarScore]:
    """Score a map and the maps of ``compare`` against the log's labelled LiDAR points.

    The maps of ``compare`` are rebuilt from the log; see the module docstring for the
    scores.
    """
    log = LogFolder(log_path)
    # log.yaml names its ontology or gives its path (a copy inside the log): compare names.
    log_ontology = load_ontology(log.calibration.ontology)
    if log_ontology.name != ontology.name:
        raise FewshotError(
            map_path / "map.yaml",
            f"ontology {ontology.name} differs from the log's {log_ontology.name}",
        )
    source = semantics_source(log, meta, len(ontology))
    # The camera classes exactly as the map gave them: its occlusion test and surface rule
    # included.
    surface = SurfaceRule.of(
        ontology.surface_classes, meta.get("surface_height"), meta.get("semantic_range")
    )
    points = collect_points(
        log,
        voxel_size=float(meta["voxel_size"]),
        ontology=ontology,
        source=source,
        occlusion=bool(meta.get("occlusion")),
        surface=surface,
    )
    keys, classes = truth_voxels(points)
    truth = (keys, classes, boundary_distance(keys, classes))
    method = str(meta.get("fusion", "range"))
    scores = [score_lidar(method, map_voxels, points, truth=truth, classes=ontology.classes)]
    for other in compare:
        voxels = rebuild_map(log_path, meta, method=other)
        scores.append(score_lidar(other, voxels, points, truth=truth, classes=ontology.classes))
    return scores


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def lidar_markdown(scores: list[LidarScore]) -> str:
    """The map table against LiDAR labels: one row per fusion method."""
    classes = list(scores[0].iou)
    ranges = [name for _, name in RANGE_BANDS]
    edges = [name for _, name in BOUNDARY_BANDS]
    header = ["fusion", *classes, "mIoU", "coverage %", "point agreement %",
              *(f"{r} m %" for r in ranges), *(f"boundary {b} vox %" for b in edges)]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    for s in scores:
        row = [
            s.method,
            *("–" if s.iou[c] is None else f"{s.iou[c]:.1f}" for c in classes),
            "–" if s.miou is None else f"{s.miou:.1f}",
            _percent(s.coverage),
            _percent(s.point_agreement),
            *(_percent(s.by_range[r]["point_agreement"]) for r in ranges),
            *(_percent(s.by_boundary_distance[b]["point_agreement"]) for b in edges),
        ]
        lines.append("| " + " | ".join(row) + " |")
    first = scores[0]
    return (
        "Against the log's labelled LiDAR points: voxel IoU (%) over the truth voxels the map "
        f"classes; point agreement over {first.points_compared} points "
        f"({first.water_points_excluded} labelled points of camera class water left out, "
        f"{first.unlabelled_points} unlabelled), by range (m) and by distance to a class "
        "boundary (voxels).\n\n" + "\n".join(lines) + "\n"
    )
