"""`fewshot synth dataset`: camera renders of a biome with dense and sparse ground truth.

```
OUT/
  dense/    # ours10 dataset folder: every pixel labelled (the renderer's ground truth)
  dense6/   # the same in offroad6 (remapped by configs/remaps/ours10.yaml)
  sparse/   # ours10, sparse coarse labels by the sparsify rules (fewshot sparsify)
  sparse6/  # sparse remapped to offroad6 (the same pixels labelled)
```
Views are taken along and beside the trail of a few worlds of the biome (a new world every
``views_per_world`` images, one view in each of that many equal stretches of the trail),
looking roughly along the trail or across it. Splits are
assigned by position: 70% train, 10% val, 20% test.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fewshot_seg.core.atomic import atomic_directory
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.synth.biomes import get_biome
from fewshot_seg.synth.camera import PinholeCamera, render
from fewshot_seg.synth.generate import generate_world
from fewshot_seg.synth.noise import stream
from fewshot_seg.synth.world import World

_R_VEHICLE_CAMERA0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class DatasetOptions:
    """Options of :func:`write_synth_dataset`.

    Attributes:
        size: (width, height) of the images.
        hfov_deg: horizontal field of view.
        views_per_world: images per generated world.
        sparse: also write the sparse folders (needs :mod:`fewshot_seg.labels.sparsify`).
        workers: processes for sparsify / remap (0 = every core).
    """

    size: tuple[int, int] = (320, 240)
    hfov_deg: float = 90.0
    views_per_world: int = 10
    sparse: bool = True
    workers: int = 0


def _inside_object(world: World, point: np.ndarray, margin: float = 0.4) -> bool:
    """Whether ``point`` (3,) is within ``margin`` m of an object's bounding volume."""
    d = np.linalg.norm(world.ell_centre - point, axis=1)
    if (d < world.ell_radius + margin).any():
        return True
    dxy = np.linalg.norm(world.cyl_base[:, :2] - point[:2], axis=1)
    return bool((dxy < world.cyl_radius + margin).any())


def random_view(
    world: World, rng: np.random.Generator, *, stretch: tuple[int, int] | None = None
) -> np.ndarray:
    """(4, 4) T_world_camera of a random view.

    On or beside the trail, about 1.2-2 m up, looking along the trail (either way) or across it,
    pitched slightly down; never inside a bush, canopy or trunk (up to 20 draws, then on the
    trail centre).

    Args:
        world: the world to look at.
        rng: the view's stream.
        stretch: ``(k, n)``: the view stands in the k-th of n equal stretches of the trail
            (k in 0..n-1), so that n views of a world spread along it as a survey's frames
            do; None: anywhere along it.
    """
    for _ in range(20):
        T = _draw_view(world, rng, stretch=stretch)
        if not _inside_object(world, T[:3, 3]):
            return T
    return _draw_view(world, rng, stretch=stretch, on_trail=True)


def _draw_view(
    world: World,
    rng: np.random.Generator,
    *,
    stretch: tuple[int, int] | None = None,
    on_trail: bool = False,
) -> np.ndarray:
    x_min, x_max, _, _ = world.extent
    lo, hi = x_min + 25.0, x_max - 25.0
    if stretch is not None:
        # Stratified along the trail: where a world's creeks and flooded flats lie is
        # spatially correlated, so views drawn anywhere saw it in clumps, and the water
        # share of a 100-image chaparral dataset's sparse labels swung by up to 7.7 points
        # of Table 2 between seeds (docs/synth.md, "The paper's biomes").
        k, n = stretch
        lo, hi = lo + (hi - lo) * k / n, lo + (hi - lo) * (k + 1) / n
    x = float(rng.uniform(lo, hi))
    trail = world.trail
    heading = float(trail.heading(np.array([x]))[0])
    if on_trail:
        lateral = 0.0
    elif rng.random() < 0.75:
        lateral = float(rng.uniform(-0.4, 0.4)) * trail.width
    else:
        lateral = float(rng.choice([-1, 1]) * rng.uniform(trail.width / 2 + 1, 10.0))
    yaw = heading + rng.normal(0, 0.3) + (np.pi if rng.random() < 0.3 else 0.0)
    if rng.random() < 0.15:
        yaw += rng.choice([-1, 1]) * np.pi / 2
    y = float(trail.centre_y(np.array([x]))[0]) + lateral
    z = float(world.surface_height(np.array([x]), np.array([y]))[0]) + rng.uniform(1.2, 2.0)
    pitch = np.radians(rng.normal(*world.biome.view_pitch))
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    R_yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    R_pitch = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = np.eye(4)
    T[:3, :3] = R_yaw @ R_pitch @ _R_VEHICLE_CAMERA0
    T[:3, 3] = (x, y, z)
    return T


def split_of(index: int, total: int) -> str:
    """70 / 10 / 20 train / val / test, interleaved so each split spans every world."""
    slot = index % 10
    return "train" if slot < 7 else ("val" if slot == 7 else "test")


def write_synth_dataset(
    out: str | os.PathLike[str],
    *,
    biome: str,
    images: int,
    seed: int,
    options: DatasetOptions = DatasetOptions(),
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, int]:
    """Render ``images`` views of a biome into the dataset folders under ``out`` (atomically).

    Args:
        out: folder to create; receives ``dense``, ``dense6`` and (with ``options.sparse``)
            ``sparse`` and ``sparse6``.
        biome: the biome preset.
        images: number of views.
        seed: everything is a function of it.
        options: image size, field of view, sparse folders.
        overwrite: replace an existing ``out``.
        progress: called as ``progress(images done, images)``.

    Returns:
        Samples written per folder name.

    Raises:
        FewshotError: unknown biome, non-positive count or size, ``out`` exists.
    """
    from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
    from fewshot_seg.formats.images import write_rgb

    preset = get_biome(biome)
    if images < 1:
        raise FewshotError("--images", "must be at least 1")
    width, height = options.size
    if width < 16 or height < 16:
        raise FewshotError("--size", "images need at least 16x16 pixels")
    camera = PinholeCamera.from_fov(width, height, options.hfov_deg)
    written: dict[str, int] = {}
    with atomic_directory(out, overwrite=overwrite) as root:
        info = DatasetInfo(
            name=f"synth_{preset.name}",
            ontology="ours10",
            source="fewshot synth",
            licence="generated",
            biome=preset.name,
            extra={
                "synth": {"seed": int(seed), "size": [width, height], "hfov_deg": options.hfov_deg}
            },
        )
        world: World | None = None
        per_world = options.views_per_world
        order = np.arange(per_world)
        with DatasetWriter(root / "dense", info) as writer:
            for i in range(images):
                if i % per_world == 0:
                    world = generate_world(preset, seed=_world_seed(seed, i // per_world))
                    # The stretches in a shuffled order: the splits go by index (split_of),
                    # and the test views should not all stand at the trail's far end.
                    order = stream(seed, "dataset/stretches", i // per_world).permutation(per_world)
                assert world is not None  # made at i = 0 (and every per_world views)
                rng = stream(seed, f"dataset/{preset.name}/view", i)
                stretch = (int(order[i % per_world]), per_world)
                view = render(world, camera, random_view(world, rng, stretch=stretch), rng=rng)
                sample = f"{preset.name}_{seed}_{i:05d}"
                image = writer.image_relpath(sample, ".jpg")
                write_rgb(writer.root / image, view.rgb)
                label = writer.write_label(sample, view.label)
                writer.add(
                    id=sample, image=image, label=label, split=split_of(i, images), source="synth"
                )
                if progress is not None:
                    progress(i + 1, images)
        written["dense"] = images
        written["dense6"] = _remap(root / "dense", root / "dense6", options.workers)
        if options.sparse:
            margin = sparse_margin(options.size)
            written["sparse"] = _sparsify(
                root / "dense", root / "sparse", seed, margin, options.workers
            )
            written["sparse6"] = _remap(root / "sparse", root / "sparse6", options.workers)
    return written


def _world_seed(seed: int, index: int) -> int:
    return int(stream(seed, "dataset/world", index).integers(0, 2**31 - 1))


def _remap(src: Path, dst: Path, workers: int) -> int:
    """ours10 dataset folder -> offroad6, by the project's remap.

    The same code as `fewshot remap ours10`.
    """
    from fewshot_seg.labels.remap import RemapOptions, remap_dataset

    return remap_dataset("ours10", src, dst, options=RemapOptions(workers=workers))


#: The sparse labeller's margin (px) at :data:`MARGIN_REFERENCE_HEIGHT` (``fewshot sparsify``'s
#: default), and the image height it is defined at: the demo's 160x120.
MARGIN_AT_REFERENCE = 2
MARGIN_REFERENCE_HEIGHT = 120


def sparse_margin(size: tuple[int, int]) -> int:
    """The sparsify margin (px) of a synthetic dataset of ``size`` (width, height).

    The labeller keeps the same distance from a class boundary in the scene at any render
    size: 2 px at 160x120, 4 px at 320x240, scaled with the shorter side and never below
    2 px. With 2 px at every size, a larger render kept more of each small region's interior,
    so small classes took more of the budget and large ones less: paso_robles's grass fell to
    33.8 % of the labelled pixels at 320x240 (Table 2: 42.4; docs/synth.md).
    """
    scaled = MARGIN_AT_REFERENCE * min(size) / MARGIN_REFERENCE_HEIGHT
    return max(MARGIN_AT_REFERENCE, int(round(scaled)))


def _sparsify(src: Path, dst: Path, seed: int, margin: int, workers: int) -> int:
    """Sparse coarse labels by the sparsify rules (the same code as `fewshot sparsify`)."""
    from fewshot_seg.labels.sparsify import SparsifyOptions, sparsify_dataset

    return sparsify_dataset(src, dst, SparsifyOptions(seed=seed, margin=margin, workers=workers))
