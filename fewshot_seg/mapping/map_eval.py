"""`fewshot map-eval`: a semantic voxel map scored against a log's ground truth.

Two kinds of truth (``--truth``): the synthetic world's voxels (this module) or a real log's
labelled LiDAR scans (:mod:`fewshot_seg.mapping.map_eval_lidar`).

The paper could rate its maps only by eye; a log from ``fewshot synth log`` carries the true
class of every occupied voxel (``gt_voxels.parquet``) and, for the ``popup`` scenario, the
hazard and the scans of its close view and of the reverse (``scenario.yaml``). Scores:

- **voxel IoU** per class and mIoU (percent) over the ground-truth voxels that the map
  holds with a class. Voxels no camera ever saw cannot get one whatever the fusion does, so
  they are reported as ``coverage`` (the share of ground-truth voxels the map classes)
  rather than counted as errors; map voxels with no ground-truth counterpart (geometry
  noise) are counted separately.
- **hazard response** (popup): scans from the hazard's first close view until at least half
  of its close-seen voxels are *obstacle* in the map; ``None`` when that never happens.
- **hazard pre-alarm** (popup): the largest share of the close-seen hazard voxels that the
  map classes *obstacle* at any scan before the hazard first shows in the camera (the first
  scan with rock pixels, ``hazard.visible_pixels`` in scenario.yaml): the rock marked from
  views that could not show it (the bush in front of it called obstacle). A map that marks
  the rock only once it is seen scores 0; one that marks it "at once" because the occluder
  is mislabelled scores high, whatever its hazard response says.
- **reverse degradation** (popup): of the voxels correctly classed just before the reverse,
  the share that no longer are after the last scan. Both maps are taken at the same stage
  of :func:`~fewshot_seg.mapping.build_map.build_map`, scan by scan: the stereo water plane that
  it fuses once after the last scan changes voxels whatever the vehicle did, so the final
  map would charge the plane's changes to the reverse.

The two time-dependent scores need the map as it was scan by scan, so the log is replayed
through :func:`~fewshot_seg.mapping.build_map.build_map` with an observer; the same replay gives
the maps of the fusion methods compared with the one evaluated (``range`` vs ``bayes``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import pandas as pd
import pydantic

from fewshot_seg.core.classes import class_index
from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.iou import label_iou
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.core.schema import Float, Int, Schema, validate
from fewshot_seg.formats import map_folder
from fewshot_seg.mapping.map_eval_lidar import evaluate_lidar
from fewshot_seg.mapping.map_voxels import classes_at, rebuild_map

if TYPE_CHECKING:
    from fewshot_seg.mapping.voxel_map import VoxelMap

#: A hazard counts as marked when this share of its close-seen voxels is of its class
#: (``hazard.class`` in scenario.yaml: obstacle).
HAZARD_MARKED_SHARE = 0.5


@dataclass
class MapScore:
    """The scores of one map (one fusion method) against the ground truth.

    Attributes:
        method: the fusion rule of the map.
        iou: per class name, IoU in percent over the classed ground-truth voxels (None for an
            empty union).
        miou: mean of the non-None IoUs (percent).
        gt_voxels: ground-truth voxels scored.
        coverage: share of them the map holds with a class.
        unmatched_map_voxels: map voxels with a class but no ground-truth voxel.
        hazard_response_frames: see the module docstring (None: never, or no hazard).
        hazard_obstacle_fraction: share of the close-seen hazard voxels that are obstacle in
            the final map (None without a hazard).
        hazard_prealarm_fraction: the largest share of the close-seen hazard voxels classed
            obstacle at a scan before the hazard first shows in the camera (None without a
            hazard).
        reverse_degraded_fraction: see the module docstring (None without a reverse).
    """

    method: str
    iou: dict[str, float | None]
    miou: float | None
    gt_voxels: int
    coverage: float
    unmatched_map_voxels: int
    hazard_response_frames: int | None = None
    hazard_obstacle_fraction: float | None = None
    hazard_prealarm_fraction: float | None = None
    reverse_degraded_fraction: float | None = None


@dataclass
class _Replay:
    """What the observer records while the log is replayed."""

    hazard_index: np.ndarray  # (H, 3) close-seen hazard voxels
    snapshot_scan: int | None  # scan whose map is kept for the reverse score
    gt_index: np.ndarray  # (G, 3)
    # the first scan in which the camera shows any of the hazard (None: unknown)
    hazard_first_seen: int | None = None
    hazard_classes: dict[int, np.ndarray] = field(default_factory=dict)  # scan -> (H,) int16
    snapshot: np.ndarray | None = None  # (G,) int16 classes at snapshot_scan
    end: np.ndarray | None = None  # (G,) int16 classes after the latest scan since then

    def __call__(self, scan: int, stamp_ns: int, vmap: VoxelMap) -> None:
        if len(self.hazard_index):
            self.hazard_classes[scan] = vmap.classes_of(self.hazard_index)
        if scan == self.snapshot_scan:
            self.snapshot = vmap.classes_of(self.gt_index)
        if self.snapshot_scan is not None and scan >= self.snapshot_scan:
            self.end = vmap.classes_of(self.gt_index)


class RefineRecord(Schema):
    """``map.yaml`` ``refine``: the guided filter's settings (``GuidedRefinement``)."""

    eps: Annotated[Float, pydantic.Field(gt=0)]
    radius_patches: Annotated[Float, pydantic.Field(gt=0)]


class MapYamlSettings(Schema):
    """What map-eval reads back from a map folder's ``map.yaml`` to rebuild and score it.

    The file holds more (counts, provenance: docs/formats.md, "The semantic voxel map"),
    which is kept as it is; these keys must be what ``fewshot map`` wrote.
    """

    model_config = pydantic.ConfigDict(extra="allow")

    voxel_size: Annotated[Float, pydantic.Field(gt=0)]
    #: The map folder's version (``map_folder.FORMAT_VERSION``); absent = 1.
    format: Annotated[Int, pydantic.Field(ge=1, le=map_folder.FORMAT_VERSION)] = 1
    fusion: str = "range"
    ontology: str = "offroad6"
    max_dt: Annotated[Float, pydantic.Field(ge=0)] = 0.05
    semantics: str | None = None
    scale: tuple[Int, Int] | None = None
    # A map written before refinement existed had none: rebuilt as it was made.
    refine: RefineRecord | None = None
    semantic_range: Annotated[Float, pydantic.Field(gt=0)] | None = None
    # A map written before the occlusion test had none: rebuilt as it was made.
    occlusion: bool = False
    # Nor had one written before the surface rule (docs/mapping.md, "Surface classes").
    surface_height: Annotated[Float, pydantic.Field(gt=0)] | None = None


def _read_map(path: Path) -> tuple[dict[str, Any], pd.DataFrame]:
    meta = read_yaml_mapping(path / "map.yaml")
    validate(MapYamlSettings, meta, path / "map.yaml", kind="map.yaml")
    return meta, map_folder.read_voxels(path, columns=["ix", "iy", "iz", "class"])


def _read_truth(log: Path) -> tuple[dict[str, Any], pd.DataFrame]:
    scenario_path = log / "scenario.yaml"
    gt_path = log / "gt_voxels.parquet"
    if not gt_path.is_file():
        raise FewshotError(gt_path, "no such file: map-eval needs a log from fewshot synth log")
    scenario = read_yaml_mapping(scenario_path) if scenario_path.is_file() else {}
    try:
        truth = pd.read_parquet(gt_path, columns=["ix", "iy", "iz", "class"])
    except Exception as exc:
        raise FewshotError(gt_path, f"not a readable voxel table: {exc}") from None
    return scenario, truth[truth["class"] >= 0]


def _score(
    method: str,
    map_voxels: pd.DataFrame,
    truth: pd.DataFrame,
    classes: tuple[str, ...],
    replay: _Replay | None,
    first_close: int | None,
    hazard_class: int | None = None,
) -> MapScore:
    gt_index = truth[["ix", "iy", "iz"]].to_numpy(np.int64)
    gt_class = truth["class"].to_numpy(np.int64)
    classed = map_voxels[map_voxels["class"] >= 0]
    map_index = classed[["ix", "iy", "iz"]].to_numpy(np.int64)
    map_class = classed["class"].to_numpy(np.int64)
    pred = classes_at(map_index, map_class, gt_index)
    observed = pred >= 0
    iou, _ = label_iou(pred[observed], gt_class[observed], len(classes))
    valid = ~np.isnan(iou)
    in_truth = classes_at(gt_index, np.zeros(len(gt_index), np.int16), map_index) >= 0
    score = MapScore(
        method=method,
        iou={
            n: (None if np.isnan(v) else round(float(v), 3))
            for n, v in zip(classes, iou, strict=True)
        },
        miou=round(float(iou[valid].mean()), 3) if valid.any() else None,
        gt_voxels=int(len(gt_index)),
        coverage=round(float(observed.mean()), 4) if len(pred) else 0.0,
        unmatched_map_voxels=int((~in_truth).sum()),
    )
    if replay is None:
        return score
    if len(replay.hazard_index) and hazard_class is not None and first_close is not None:
        # (scans, H); a scan that was not fused (no pose) keeps the previous scan's map.
        history = np.full((max(replay.hazard_classes) + 1, len(replay.hazard_index)), -1)
        for scan in range(len(history)):
            history[scan] = replay.hazard_classes.get(scan, history[scan - 1] if scan else -1)
        as_hazard = history == hazard_class  # (scans, H)
        share = as_hazard.mean(axis=1)
        marked = np.flatnonzero(share[first_close:] >= HAZARD_MARKED_SHARE)
        score.hazard_response_frames = int(marked[0]) if len(marked) else None
        if replay.hazard_first_seen is not None:
            before = share[: replay.hazard_first_seen]
            score.hazard_prealarm_fraction = round(float(before.max()) if len(before) else 0.0, 4)
        final = classes_at(map_index, map_class, replay.hazard_index)
        score.hazard_obstacle_fraction = round(float((final == hazard_class).mean()), 4)
    if replay.snapshot is not None and replay.end is not None:
        correct_before = replay.snapshot == gt_class
        if correct_before.any():
            # After the last scan, not the final map: see the module docstring.
            lost = correct_before & (replay.end != gt_class)
            score.reverse_degraded_fraction = round(float(lost.sum() / correct_before.sum()), 5)
    return score


def _replay(
    log: Path,
    meta: dict[str, Any],
    method: str,
    scenario: dict[str, Any],
    truth: pd.DataFrame,
) -> tuple[_Replay, pd.DataFrame]:
    """Rebuild the map of ``log`` with ``method``, recording the hazard and pre-reverse map.

    Returns the recorder and the final voxels.
    """
    hazard = scenario.get("hazard") or {}
    close = np.asarray(hazard.get("close_voxels") or np.zeros((0, 4)), dtype=np.int64)
    reverse = (scenario.get("events") or {}).get("reverse_scan")
    seen = np.flatnonzero(np.asarray(hazard.get("visible_pixels") or [], dtype=np.int64) > 0)
    recorder = _Replay(
        hazard_index=close[:, :3].reshape(-1, 3),
        hazard_first_seen=int(seen[0]) if len(seen) else None,
        snapshot_scan=int(reverse["index"]) - 1 if reverse else None,
        gt_index=truth[["ix", "iy", "iz"]].to_numpy(np.int64),
    )
    return recorder, rebuild_map(log, meta, method=method, observer=recorder)


TRUTHS = ("auto", "voxels", "lidar-labels")


def evaluate_map(
    map_path: str | os.PathLike[str],
    log_path: str | os.PathLike[str],
    *,
    compare: tuple[str, ...] | None = None,
    truth: str = "auto",
) -> list:
    """Score a map folder and, rebuilt from the same log, the maps of other fusion methods.

    Args:
        map_path: a folder written by ``fewshot map``.
        log_path: the log it was made from: a synthetic log (``gt_voxels.parquet``) or a
            log with labelled LiDAR scans (``lidar_labels/``).
        compare: other fusion methods to rebuild and score; None = the other of
            ``range`` / ``bayes``; ``()`` = none.
        truth: ``voxels`` (the synthetic ground truth), ``lidar-labels`` or ``auto`` (the
            synthetic truth when the log has it, else the LiDAR labels).

    Returns:
        The map's score first, then one per compared method: :class:`MapScore` for
        ``voxels``, :class:`~fewshot_seg.mapping.map_eval_lidar.LidarScore` otherwise.

    Raises:
        FewshotError: not a map folder, no truth of the kind asked for, mismatched voxel
            sizes or ontologies, bad label files.
    """
    map_path, log_path = Path(map_path), Path(log_path)
    if truth not in TRUTHS:
        raise FewshotError("--truth", f"unknown {truth!r} (known: {', '.join(TRUTHS)})")
    if not map_path.is_dir():
        raise FewshotError(map_path, "no such map folder")
    if not log_path.is_dir():
        raise FewshotError(log_path, "no such log folder")
    meta, map_voxels = _read_map(map_path)
    if truth == "auto":
        has_voxels = (log_path / "gt_voxels.parquet").is_file()
        truth = (
            "voxels" if has_voxels or not (log_path / "lidar_labels").is_dir() else "lidar-labels"
        )
    method = str(meta.get("fusion", "range"))
    if compare is None:
        compare = tuple(m for m in ("range", "bayes") if m != method)
    if truth == "lidar-labels":
        ontology = load_ontology(str(meta.get("ontology", "offroad6")))
        return evaluate_lidar(
            map_path,
            log_path,
            meta=meta,
            map_voxels=map_voxels,
            ontology=ontology,
            compare=compare,
        )
    scenario, truth_voxels = _read_truth(log_path)
    gt_size = (scenario.get("gt_voxels") or {}).get("voxel_size")
    if gt_size is not None and abs(float(gt_size) - float(meta["voxel_size"])) > 1e-9:
        raise FewshotError(
            map_path / "map.yaml",
            f"voxel size {meta['voxel_size']} differs from the ground truth's {gt_size}",
        )
    ontology = load_ontology(str(meta.get("ontology", "offroad6")))
    if scenario.get("ontology") and scenario["ontology"] != ontology.name:
        raise FewshotError(
            map_path / "map.yaml",
            f"ontology {ontology.name} differs from the ground truth's {scenario['ontology']}",
        )
    timed = bool(scenario.get("hazard") or (scenario.get("events") or {}).get("reverse_scan"))
    first = (scenario.get("events") or {}).get("first_close_scan")
    first_close = int(first["index"]) if first else None
    # The class the hazard should be mapped as, named by the scenario (``hazard.class``).
    hazard = scenario.get("hazard") or {}
    hazard_class = class_index(ontology, str(hazard["class"])) if "class" in hazard else None
    scores = []
    replay = _replay(log_path, meta, method, scenario, truth_voxels)[0] if timed else None
    scores.append(
        _score(
            method, map_voxels, truth_voxels, ontology.classes, replay, first_close, hazard_class
        )
    )
    for other in compare:
        replay, voxels = _replay(log_path, meta, other, scenario, truth_voxels)
        scores.append(
            _score(
                other,
                voxels,
                truth_voxels,
                ontology.classes,
                replay if timed else None,
                first_close,
                hazard_class,
            )
        )
    return scores
