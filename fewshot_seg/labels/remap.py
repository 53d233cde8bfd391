"""`fewshot remap`: a source dataset into a dataset folder in the target ontology.

The source is YCOR, RELLIS-3D or an ours10 dataset folder; the target ontology (offroad6) and
the table come from the remap's YAML.

Per-sample work (decode, lookup table, crop / resize, encode) runs in a process pool; the
parent only collects manifest rows, so the remap costs little more than decoding and
re-encoding the labels (``benchmarks/bench_remap.py``).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Remap, load_remap
from fewshot_seg.core.parallel import parallel_map
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import image_size, read_label, read_rgb, write_label, write_rgb
from fewshot_seg.labels.sources import SourcePair, find_pairs, pairs_from_dataset

ProgressCallback = Callable[[int, int], None]
"""Called as ``progress(done, total)`` after each sample."""


@dataclass(frozen=True)
class RemapOptions:
    """Options of :func:`remap_dataset`.

    Attributes:
        crop_bottom: rows removed from the bottom of image and label (pixels).
        resize: (width, height) of the output; images area-interpolated, labels
            nearest-neighbour. Applied after the crop.
        sample: keep a random subset of this many samples (all when None or larger).
        seed: seed of that subset.
        keep_splits: keep only samples of these splits (after the layout assigns them).
        split: split given to samples the layout leaves without one.
        biome: the biome column (default: the remap config's ``biome``).
        workers: processes for the per-sample work (1 = in this process).
    """

    crop_bottom: int = 0
    resize: tuple[int, int] | None = None
    sample: int | None = None
    seed: int = 0
    keep_splits: tuple[str, ...] = ()
    split: str | None = None
    biome: str | None = None
    workers: int = 0


def protocol_options(remap: Remap, name: str, base: RemapOptions) -> RemapOptions:
    """``base`` with a named preset of the remap config's ``protocols`` applied on top."""
    protocols = remap.config.get("protocols") or {}
    if name not in protocols:
        known = ", ".join(protocols) or "none"
        raise FewshotError(remap.path, f"no protocol {name!r} (known: {known})")
    preset = dict(protocols[name])
    resize = preset.get("resize")
    return replace(
        base,
        crop_bottom=int(preset.get("crop_bottom", base.crop_bottom)),
        resize=tuple(resize) if resize else base.resize,
        sample=preset.get("sample", base.sample),
        seed=int(preset.get("seed", base.seed)),
        keep_splits=tuple(preset.get("keep_splits", base.keep_splits)),
        split=preset.get("split", base.split),
    )


def select_pairs(pairs: list[SourcePair], options: RemapOptions) -> list[SourcePair]:
    """Assign default splits, filter by split, then draw the seeded random subset."""
    if options.split:
        pairs = [p if p.split else replace(p, split=options.split) for p in pairs]
    if options.keep_splits:
        pairs = [p for p in pairs if p.split in options.keep_splits]
    if options.sample is not None and options.sample < len(pairs):
        rng = np.random.default_rng(options.seed)
        keep = np.sort(rng.choice(len(pairs), size=options.sample, replace=False))
        pairs = [pairs[i] for i in keep]
    return pairs


def transform_label(label: np.ndarray, options: RemapOptions) -> np.ndarray:
    """Crop and nearest-neighbour resize an (H, W) uint8 label as the options say."""
    if options.crop_bottom:
        label = label[: label.shape[0] - options.crop_bottom]
    if options.resize is not None and (label.shape[1], label.shape[0]) != options.resize:
        label = cv2.resize(label, options.resize, interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(label)


def transform_image(rgb: np.ndarray, options: RemapOptions) -> np.ndarray:
    """Crop and area-interpolate an (H, W, 3) uint8 image as the options say."""
    if options.crop_bottom:
        rgb = rgb[: rgb.shape[0] - options.crop_bottom]
    if options.resize is not None and (rgb.shape[1], rgb.shape[0]) != options.resize:
        rgb = cv2.resize(rgb, options.resize, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb)


# Worker state, set once per process by _init_worker (the remap table is not re-sent with
# every sample).
_WORKER: dict[str, object] = {}


def _init_worker(remap: Remap, options: RemapOptions, root: str) -> None:
    _WORKER.update(remap=remap, options=options, root=Path(root))


def _remap_one(pair: SourcePair) -> dict[str, str]:
    remap: Remap = _WORKER["remap"]  # type: ignore[assignment]
    options: RemapOptions = _WORKER["options"]  # type: ignore[assignment]
    root: Path = _WORKER["root"]  # type: ignore[assignment]
    reencode = bool(options.crop_bottom) or options.resize is not None
    label_rel = ""
    size = None
    if pair.label is not None:
        raw = read_label(pair.label, remap.source)
        if options.crop_bottom >= raw.shape[0]:
            raise FewshotError(
                pair.label, f"--crop-bottom {options.crop_bottom} removes all {raw.shape[0]} rows"
            )
        label = transform_label(remap.apply(raw, pair.label), options)
        label_rel = DatasetWriter.label_relpath(pair.id)
        write_label(root / label_rel, label)
        size = (raw.shape[1], raw.shape[0])
    if reencode:
        rgb = read_rgb(pair.image)
        image_dims = (rgb.shape[1], rgb.shape[0])
        # Re-encoded images are written losslessly: a second JPEG pass would add artefacts
        # to every test image.
        image_rel = DatasetWriter.image_relpath(pair.id, ".png")
    else:
        image_dims = image_size(pair.image)
        image_rel = DatasetWriter.image_relpath(pair.id, pair.image.suffix)
    if size is not None and image_dims != size:
        raise FewshotError(
            pair.image,
            f"image is {image_dims[0]}x{image_dims[1]} but its label {pair.source_label} "
            f"is {size[0]}x{size[1]}",
        )
    if reencode:
        write_rgb(root / image_rel, transform_image(rgb, options))
    else:
        shutil.copyfile(pair.image, root / image_rel)
    return {
        "id": pair.id,
        "image": image_rel,
        "label": label_rel,
        "biome": pair.biome or options.biome or "",
        "source": pair.source,
        "split": pair.split,
        "source_label": pair.source_label,
    }


def map_samples(
    pairs: list[SourcePair],
    remap: Remap,
    *,
    options: RemapOptions,
    root: Path,
    progress: ProgressCallback | None = None,
) -> Iterator[dict[str, str]]:
    """Remap every pair into ``root``, yielding manifest rows in input order."""
    total = len(pairs)
    rows = parallel_map(
        _remap_one,
        pairs,
        workers=options.workers,
        initializer=_init_worker,
        initargs=(remap, options, str(root)),
    )
    for done, row in enumerate(rows, 1):
        if progress:
            progress(done, total)
        yield row


def remap_dataset(
    remap: Remap | str,
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    options: RemapOptions = RemapOptions(),
    list_file: str | os.PathLike[str] | None = None,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> int:
    """Remap a source dataset into a dataset folder at ``dst``.

    Args:
        remap: a :class:`Remap` or the name / path of its YAML.
        src: the source root (layout per the remap's ``layout``).
        dst: the dataset folder to write (must not exist unless ``overwrite``).
        options: crop, resize, subset, split and worker options.
        list_file: a release split list instead of globbing the layout.
        overwrite: replace an existing ``dst``.
        progress: called after each sample.

    Returns:
        The number of samples written.

    Raises:
        FewshotError: empty source, unknown raw values (naming the file and values), corrupt
            or mismatched files. ``dst`` is then left as it was.
    """
    if not isinstance(remap, Remap):
        remap = load_remap(remap)
    refuse_output_inside_inputs(dst, [src, list_file])
    layout = remap.config.get("layout") or {}
    kind = layout.get("kind", "paired_files")
    defaults = {k: str(remap.config.get(k) or "") for k in ("biome", "licence", "dataset_source")}
    if kind == "dataset_folder":
        if list_file is not None:
            raise FewshotError(list_file, "--list applies to paired-file sources only")
        pairs, source_info = pairs_from_dataset(src, remap.source.name)
        # A remapped dataset folder keeps what its dataset.yaml says about itself.
        defaults = {
            "biome": source_info.biome or defaults["biome"],
            "licence": source_info.licence or defaults["licence"],
            "dataset_source": source_info.source or defaults["dataset_source"],
        }
    elif kind == "paired_files":
        pairs = find_pairs(layout, src, where=remap.path, list_file=list_file)
    else:
        raise FewshotError(remap.path, f"unknown layout kind {kind!r}")
    if options.crop_bottom < 0:
        raise FewshotError("--crop-bottom", "must be >= 0")
    options = replace(options, biome=options.biome or defaults["biome"])
    source_name = defaults["dataset_source"] or remap.source.name
    pairs = [p if p.source else replace(p, source=source_name) for p in pairs]
    pairs = select_pairs(pairs, options)
    if not pairs:
        raise FewshotError(src, "no samples left after the split filter")
    info = DatasetInfo(
        name=Path(dst).name,
        ontology=remap.target.name,
        source=source_name,
        licence=defaults["licence"],
        biome=options.biome or "",
        extra={"remap": remap.name},
    )
    with DatasetWriter(dst, info, overwrite=overwrite) as writer:
        for row in map_samples(pairs, remap, options=options, root=writer.root, progress=progress):
            writer.add(**row)
    return len(pairs)
