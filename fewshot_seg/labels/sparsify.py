"""`fewshot sparsify`: simulate the paper's sparse coarse labelling from dense labels.

The paper's labellers mark well under 30% of an image, coarsely, with a brush that never
crosses a class boundary, spending their effort on minority classes (rocks, water, logs)
and the ground around them, while large open ground, grass and sky are mostly left out.
For each image this module:

1. erodes every class region by ``margin`` px (a Euclidean disc): a labelled pixel never
   lies within ``margin`` of another class or of an unlabelled pixel. One grey erosion and
   one dilation give every class at once (a pixel is interior iff min == max over the disc);
2. splits the budget ``max_labeled * H * W`` evenly over the classes present (water
   filling: a class gets at most ``fill_cap`` of its interior, the rest flows on to the
   others), so a small class gets a large share of its own pixels and a large one a small
   share;
3. paints brush discs, minority classes first, each disc clipped to its class's interior.
   Seeds are drawn (Gumbel top-k, seeded) with weights that favour the surroundings of
   minority classes, so the ground next to a rock is labelled before open ground far away.
   Every class with interior pixels gets one disc before any class gets a second, which is
   what keeps a label on each class with room for one.

Images are independent and run in a process pool; each image's random stream is seeded by
``(seed, crc32(sample id))``, so the output does not depend on the number of workers.

The erosion and dilation are OpenCV's: ``skimage.morphology.erosion`` / ``dilation`` by the
same disc give identical images but ``benchmarks/bench_skimage.py`` measures them 80-104x
slower on a 1024 x 512 label (``skimage.filters.rank``: 140-580x), and this runs per image.
"""

from __future__ import annotations

import os
import shutil
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX
from fewshot_seg.core.parallel import parallel_map
from fewshot_seg.formats.dataset import DatasetWriter, read_dataset
from fewshot_seg.formats.images import read_label, write_label

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class SparsifyOptions:
    """Options of :func:`sparsify_label` / :func:`sparsify_dataset`.

    Attributes:
        max_labeled: at most this share of each image's pixels is labelled (0..1).
        margin: no labelled pixel within this many pixels (Euclidean) of a class boundary.
        seed: seed of the random brush placement.
        fill_cap: at most this share of a class's interior pixels is labelled (coarse:
            never the whole region).
        minority_share: classes covering less than this share of the image's labelled
            pixels are minorities, whose surroundings are labelled first.
        blobs_per_class: brush radius chosen so a class's quota takes about this many discs.
        surround_px: length scale (pixels) of the preference for minority surroundings;
            0 picks 5% of the image diagonal.
        workers: processes (0 = every core).
    """

    max_labeled: float = 0.30
    margin: int = 2
    seed: int = 0
    fill_cap: float = 0.6
    minority_share: float = 0.10
    blobs_per_class: int = 6
    surround_px: float = 0.0
    workers: int = 0

    def check(self) -> None:
        """Raise a :class:`FewshotError` naming the option that is out of range."""
        if not 0.0 < self.max_labeled <= 1.0:
            raise FewshotError("--max-labeled", f"must be in (0, 1], got {self.max_labeled}")
        if self.margin < 0:
            raise FewshotError("--margin", f"must be >= 0, got {self.margin}")
        if not 0.0 < self.fill_cap <= 1.0:
            raise FewshotError("fill_cap", f"must be in (0, 1], got {self.fill_cap}")
        if self.blobs_per_class < 1:
            raise FewshotError("blobs_per_class", "must be >= 1")


@lru_cache(maxsize=64)
def disc(radius: int) -> np.ndarray:
    """(2r+1, 2r+1) uint8 Euclidean disc: 1 where dx^2 + dy^2 <= r^2 (cached: read only)."""
    r = int(radius)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= r * r).astype(np.uint8)


def interior_mask(dense: np.ndarray, margin: int) -> np.ndarray:
    """Pixels whose whole disc of radius ``margin`` holds one class (no boundary near).

    Args:
        dense: (H, W) uint8 class indices, 255 unlabelled (which counts as another class).
        margin: radius in pixels.

    Returns:
        (H, W) bool; False at every 255 pixel. The image border is not a boundary.
    """
    valid = dense != IGNORE_INDEX
    if margin <= 0:
        return valid
    kernel = disc(margin)
    # cv2's default border for erode / dilate is neutral (max / min), so the image edge
    # does not erode the regions that touch it.
    low = cv2.erode(dense, kernel)
    high = cv2.dilate(dense, kernel)
    return (low == high) & valid


def _quotas(caps: np.ndarray, budget: int) -> np.ndarray:
    """Water filling: an equal share of ``budget`` per class, capped, leftovers passed on."""
    quota = np.zeros_like(caps)
    order = np.argsort(caps, kind="stable")
    remaining = budget
    for left, c in zip(range(len(order), 0, -1), order, strict=True):
        quota[c] = min(caps[c], remaining // left)
        remaining -= quota[c]
    return quota


def sparsify_label(
    dense: np.ndarray, options: SparsifyOptions, rng: np.random.Generator
) -> np.ndarray:
    """A sparse coarse label from a dense one, by the paper's labelling rules.

    Args:
        dense: (H, W) uint8 class indices, 255 unlabelled.
        options: budget, margin and brush options.
        rng: the random stream of this image.

    Returns:
        (H, W) uint8: a subset of ``dense`` (other pixels 255), at most
        ``floor(max_labeled * H * W)`` labelled pixels, none within ``margin`` of a boundary.
    """
    height, width = dense.shape
    sparse = np.full_like(dense, IGNORE_INDEX)
    interior = interior_mask(dense, options.margin)
    if not interior.any():
        return sparse
    classes = np.arange(256)
    area = np.bincount(dense.ravel(), minlength=256)
    area[IGNORE_INDEX] = 0
    inner = np.bincount(dense[interior], minlength=256)
    present = classes[inner > 0]
    budget = int(np.floor(options.max_labeled * height * width))
    caps = np.maximum(1, np.floor(options.fill_cap * inner[present])).astype(np.int64)
    quota = dict(zip(present.tolist(), _quotas(caps, budget).tolist(), strict=True))

    # Seed weights: minority pixels 1; elsewhere decaying with the distance to a minority.
    labelled_total = max(1, int(area.sum()))
    minority = present[area[present] < options.minority_share * labelled_total]
    weight = np.ones((height, width), dtype=np.float32)
    if minority.size and minority.size < present.size:
        is_minority = np.isin(dense, minority)
        distance = cv2.distanceTransform((~is_minority).astype(np.uint8), cv2.DIST_L2, 5)
        scale = options.surround_px or 0.05 * float(np.hypot(height, width))
        weight = np.where(is_minority, 1.0, np.exp(-distance / scale) + 1e-3).astype(np.float32)

    # Minority first: classes in ascending order of their dense area.
    order = present[np.argsort(area[present], kind="stable")]
    plans = []
    for c in order.tolist():
        region = interior & (dense == c)
        ys, xs = np.nonzero(region)
        # Gumbel top-k: a weighted random order of the candidate seeds, without replacement.
        keys = np.log(weight[ys, xs]) - np.log(-np.log(rng.random(ys.size)))
        ranked = np.argsort(-keys, kind="stable")[: min(ys.size, 4096)]
        radius = int(np.sqrt(quota[c] / (np.pi * options.blobs_per_class)))
        radius = int(np.clip(radius, 2, max(2, min(height, width) // 8)))
        plans.append([c, region, ys[ranked], xs[ranked], radius, 0, 0])

    used = 0
    # The first discs share the budget evenly, so a tiny budget cannot be spent on the first
    # classes before the last ones get their guaranteed label.
    first_share = max(1, budget // max(1, len(plans)))

    def paint(plan: list, *, first: bool) -> bool:
        """Paint the plan's next seed; False when the class is done."""
        nonlocal used
        c, region, ys, xs, radius, next_seed, done = plan
        while next_seed < ys.size:
            y, x = int(ys[next_seed]), int(xs[next_seed])
            next_seed += 1
            plan[5] = next_seed
            if sparse[y, x] != IGNORE_INDEX:
                continue  # already inside an earlier disc: spread the blobs instead
            r = radius
            while True:
                y0, y1 = max(0, y - r), min(height, y + r + 1)
                x0, x1 = max(0, x - r), min(width, x + r + 1)
                brush = disc(r)[y0 - y + r : y1 - y + r, x0 - x + r : x1 - x + r].astype(bool)
                new = brush & region[y0:y1, x0:x1] & (sparse[y0:y1, x0:x1] == IGNORE_INDEX)
                count = int(new.sum())
                fits = used + count <= budget and (
                    count <= first_share if first else done + count <= quota[c]
                )
                if fits or r == 0 or not first:
                    break
                r //= 2  # the guaranteed first disc shrinks until it fits the budget
            if not fits:
                return False
            sparse[y0:y1, x0:x1][new] = c
            used += count
            plan[6] = done + count
            return True
        return False

    for plan in plans:  # one disc per class first: every class with room keeps a label
        paint(plan, first=True)
    for plan in plans:
        while plan[6] < quota[plan[0]] and paint(plan, first=False):
            pass
    return sparse


def sparsify_sample(dense: np.ndarray, sample_id: str, options: SparsifyOptions) -> np.ndarray:
    """:func:`sparsify_label` with the sample's own random stream.

    Seeded by ``(options.seed, crc32(sample_id))``: what ``fewshot sparsify`` writes for that
    sample of a dataset, whatever the other samples and the number of workers.

    Args:
        dense: (H, W) uint8 class indices, 255 unlabelled.
        sample_id: the sample's manifest id.
        options: the rules and the seed.

    Returns:
        (H, W) uint8 sparse label, 255 unlabelled.
    """
    rng = np.random.default_rng([options.seed, zlib.crc32(sample_id.encode("utf-8"))])
    return sparsify_label(dense, options, rng)


_WORKER: dict[str, object] = {}


def _init_worker(options: SparsifyOptions, root: str) -> None:
    _WORKER.update(options=options, root=Path(root))


def _sparsify_one(job: tuple[str, str, str, str, int]) -> int:
    sample_id, label_path, image_path, image_rel, num_classes = job
    options: SparsifyOptions = _WORKER["options"]  # type: ignore[assignment]
    root: Path = _WORKER["root"]  # type: ignore[assignment]
    dense = read_label(label_path)
    if dense.dtype != np.uint8:
        raise FewshotError(label_path, "label PNG must be 8-bit")
    bad = (dense >= num_classes) & (dense != IGNORE_INDEX)
    if bad.any():
        values = ", ".join(str(v) for v in np.unique(dense[bad])[:10])
        raise FewshotError(label_path, f"label values {values} are not classes or 255")
    sparse = sparsify_sample(dense, sample_id, options)
    write_label(root / DatasetWriter.label_relpath(sample_id), sparse)
    shutil.copyfile(image_path, root / image_rel)
    return int((sparse != IGNORE_INDEX).sum())


def sparsify_dataset(
    dense: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    options: SparsifyOptions = SparsifyOptions(),
    *,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
) -> int:
    """Write a sparse coarse copy of a dense dataset folder.

    Images are copied, labels sparsified, manifest columns kept (samples without a label are
    left out: there is nothing to sparsify).

    Returns:
        The number of samples written.

    Raises:
        FewshotError: a bad option, an unreadable dataset or label.
    """
    options.check()
    refuse_output_inside_inputs(dst, [dense])
    dataset = read_dataset(dense)
    samples = [s for s in dataset.samples() if s.label is not None]
    if not samples:
        raise FewshotError(dense, "no labelled samples to sparsify")
    # The source's own fields, the output's name, its provenance added to the source's.
    info = replace(
        dataset.info,
        name=Path(dst).name,
        extra={
            **dataset.info.extra,
            "sparsify": {
                "from": dataset.info.name,
                **{k: v for k, v in asdict(options).items() if k != "workers"},
            },
        },
    )
    num_classes = dataset.ontology.num_classes
    with DatasetWriter(dst, info, overwrite=overwrite) as writer:
        jobs = []
        for s in samples:
            image_rel = writer.image_relpath(s.id, s.image.suffix)
            jobs.append((s.id, str(s.label), str(s.image), image_rel, num_classes))
            writer.add(
                id=s.id,
                image=image_rel,
                label=writer.label_relpath(s.id),
                biome=s.biome,
                source=s.source,
                split=s.split,
                source_label=s.source_label,
            )
        rows = parallel_map(
            _sparsify_one,
            jobs,
            workers=options.workers,
            initializer=_init_worker,
            initargs=(options, str(writer.root)),
        )
        for done, _ in enumerate(rows, 1):
            if progress:
                progress(done, len(jobs))
    return len(samples)
