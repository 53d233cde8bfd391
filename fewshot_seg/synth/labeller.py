"""`fewshot synth frames-to-dataset`: the labeller of a simulated drive.

The paper's loop is drive -> pick frames (`fewshot select`) -> a person labels them sparsely
and coarsely -> retrain. On a log with per-frame camera labels (``labels/<camera>/<ns>.png``,
written by ``fewshot synth log --labels``) this module stands in for the person: the picked
frames become a dataset folder whose labels are the log's ground truth passed through
exactly the code that made the training data, so the picks are labelled as the out-of-biome
datasets were:

1. the frames' images (copied byte for byte) and dense labels, in the labels' ontology
   (``camera_labels`` of log.yaml; ours10 for a synthetic log), as a dataset folder;
2. :func:`fewshot_seg.labels.sparsify.sparsify_dataset` (``fewshot sparsify``; skipped with
   ``dense``, for a test set);
3. :func:`fewshot_seg.labels.remap.remap_dataset` by the ``camera_labels`` remap to the log's
   ontology (``fewshot remap``; ours10 -> offroad6), as ``fewshot synth dataset`` makes
   ``sparse6`` from ``dense``.

Sample ids are ``<camera>_<stamp_ns>`` (the stem of the frame's name in ``fewshot select``'s
``selection.csv``); the biome of a sample is the log's (``scenario.yaml``), per segment for a
survey. The output is written atomically (the intermediate folders live inside its
temporary folder).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from fewshot_seg.core.atomic import atomic_directory, refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.layout import CAMERA_LABELS_FOLDER
from fewshot_seg.formats.logs.point_labels import PointLabelSpec
from fewshot_seg.labels.sparsify import SparsifyOptions

if TYPE_CHECKING:
    from fewshot_seg.formats.dataset import DatasetInfo
    from fewshot_seg.formats.logs.folder import LogFolder


def _biome_of(log_root: Path, stamps: np.ndarray) -> list[str]:
    """The biome of each frame from the log's ``scenario.yaml`` (a survey's per segment).

    Empty strings when the log has none.
    """
    path = log_root / "scenario.yaml"
    if not path.is_file():
        return [""] * len(stamps)
    meta = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    biomes = np.full(len(stamps), str(meta.get("biome") or meta.get("seen_biome") or ""), object)
    for segment in meta.get("segments") or []:
        inside = (stamps >= segment["first_stamp_ns"]) & (stamps <= segment["last_stamp_ns"])
        biomes[inside] = segment["biome"]
    return [str(b) for b in biomes]


def frames_to_dataset(
    log: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    stamps: np.ndarray | None = None,
    camera: str | None = None,
    dense: bool = False,
    split: str = "train",
    sparsify: SparsifyOptions = SparsifyOptions(),
    overwrite: bool = False,
) -> int:
    """Write the frames of a log with camera labels as a dataset folder in the log's ontology.

    Args:
        log: a log folder with ``labels/<camera>/``.
        out: the dataset folder to create.
        stamps: (N,) int64 ns of the frames, in the order of the manifest (None: every frame
            of the camera).
        camera: the log camera (None: the first in log.yaml).
        dense: keep every labelled pixel (a test set) instead of the sparsify rules.
        split: the manifest split of every sample (``train``, ``val``, ``test`` or empty).
        sparsify: the sparsify rules and seed (``fewshot sparsify``'s options; workers too).
        overwrite: replace an existing ``out``.

    Returns:
        The number of samples written.

    Raises:
        FewshotError: not a log, an unknown camera, a frame without an image or a label,
            labels in another ontology without a remap, bad sparsify options, ``out`` exists.
    """
    from fewshot_seg.core.ontology import load_ontology
    from fewshot_seg.formats.dataset import SPLITS, DatasetInfo
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.formats.logs.log_yaml import CAMERA_LABELS_KEY
    from fewshot_seg.formats.logs.point_labels import label_remap
    from fewshot_seg.labels.remap import RemapOptions, remap_dataset
    from fewshot_seg.labels.sparsify import sparsify_dataset

    if split not in SPLITS:
        raise FewshotError("--split", f"must be one of train, val, test or empty, got {split!r}")
    sparsify.check()
    log_root = Path(log)
    refuse_output_inside_inputs(out, [log_root])
    folder = LogFolder(log_root)
    camera = camera or next(iter(folder.calibration.cameras), None)
    if camera not in folder.cameras:
        raise FewshotError(log_root, f"no camera {camera!r} in log.yaml")
    stamps = folder.cameras[camera].stamps if stamps is None else np.asarray(stamps, np.int64)
    if len(stamps) == 0:
        raise FewshotError(log_root / "camera" / camera, "no frames to label")
    spec = folder.calibration.camera_labels
    target = load_ontology(folder.calibration.ontology)
    # Checks the ontologies before any work: labels in another ontology need a remap.
    label_remap(spec or _as_is(folder), target, where=log_root / "log.yaml", key=CAMERA_LABELS_KEY)
    pairs = _labelled_frames(folder, camera, stamps)
    biomes = _biome_of(log_root, np.asarray(stamps, np.int64))
    info = DatasetInfo(
        name=Path(out).name,
        ontology=folder.camera_labels_ontology,
        source=f"log {log_root.name}",
        licence="",
        biome=biomes[0],
    )
    with atomic_directory(out, overwrite=overwrite) as root:
        stage = root / ".dense"
        _write_dense(stage, info, camera, pairs, biomes, split)
        if not dense:
            sparsify_dataset(stage, root / ".sparse", sparsify)
            stage = root / ".sparse"
        if spec is not None and spec.remap is not None:
            remap_dataset(
                spec.remap,
                stage,
                root / ".remapped",
                options=RemapOptions(workers=sparsify.workers),
            )
            stage = root / ".remapped"
        for entry in os.listdir(stage):
            os.replace(stage / entry, root / entry)
        for scratch in (".dense", ".sparse", ".remapped"):
            shutil.rmtree(root / scratch, ignore_errors=True)
        _record_provenance(
            root, log_root, camera, dense=dense, sparsify=sparsify, name=Path(out).name
        )
    return len(pairs)


def _labelled_frames(
    folder: LogFolder, camera: str, stamps: np.ndarray
) -> list[tuple[int, Path, Path]]:
    """(stamp, image, label) of each frame, every label checked before anything is written.

    Raises:
        FewshotError: a frame without an image or a label, a label of another size than its
            image or with a value that is no class.
    """
    from fewshot_seg.core.ontology import load_ontology
    from fewshot_seg.formats.dataset import check_label_fits_image, check_label_values
    from fewshot_seg.formats.images import image_size, read_label

    classes = load_ontology(folder.camera_labels_ontology).num_classes
    pairs = []
    for stamp in stamps:
        image = folder.cameras[camera].files.get(int(stamp))
        if image is None:
            raise FewshotError(
                folder.root / "camera" / camera, f"no frame with stamp {int(stamp)} in this camera"
            )
        label_path = folder.camera_label_path(camera, int(stamp))
        # The sparsify and remap stages would catch a bad label too, but a dense set of the
        # log's own ontology passes through neither.
        label = read_label(label_path)
        check_label_values(label, classes, label_path)
        width, height = image_size(image)
        check_label_fits_image(label, (height, width), label_path)
        pairs.append((int(stamp), image, label_path))
    return pairs


def _write_dense(
    stage: Path,
    info: DatasetInfo,
    camera: str,
    pairs: list[tuple[int, Path, Path]],
    biomes: list[str],
    split: str,
) -> None:
    """The frames and their labels, copied byte for byte, as a dataset folder at ``stage``."""
    from fewshot_seg.formats.dataset import DatasetWriter

    with DatasetWriter(stage, info) as writer:
        for (stamp, image, label), biome in zip(pairs, biomes, strict=True):
            sample = f"{camera}_{stamp}"
            image_rel = writer.image_relpath(sample, image.suffix)
            shutil.copyfile(image, writer.root / image_rel)
            label_rel = writer.label_relpath(sample)
            shutil.copyfile(label, writer.root / label_rel)
            writer.add(
                id=sample,
                image=image_rel,
                label=label_rel,
                biome=biome,
                source=info.source,
                split=split,
            )


def _as_is(folder: LogFolder) -> PointLabelSpec:
    """The spec of camera labels in the log's own ontology (no ``camera_labels`` entry)."""
    return PointLabelSpec(ontology=folder.calibration.ontology)


def _record_provenance(
    root: Path, log: Path, camera: str, *, dense: bool, sparsify: SparsifyOptions, name: str
) -> None:
    """Name the dataset and say in its ``dataset.yaml`` which log and rules made it."""
    from fewshot_seg.formats.dataset import amend_dataset, read_dataset

    rules = {k: v for k, v in asdict(sparsify).items() if k != "workers"}
    frames = {
        "log": str(log),
        "camera": camera,
        "labels": "dense" if dense else {"sparsify": rules},
    }
    # The stages' manifests name each other's files as the source label: name the log's.
    stamps = read_dataset(root, check_files=False).manifest["id"].str.rsplit("_", n=1).str[1]
    amend_dataset(
        root,
        name=name,
        extra={"frames": frames},
        source_labels=[f"{CAMERA_LABELS_FOLDER}/{camera}/{stamp}.png" for stamp in stamps],
    )
