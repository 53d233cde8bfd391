"""A biome's world from a seed: terrain, trails, water, then the objects on it.

The world itself (:class:`~fewshot_seg.synth.world.World`, its frames and units) is in
:mod:`fewshot_seg.synth.world`; the terrain fields in :mod:`fewshot_seg.synth.terrain`; the
object scatterers in :mod:`fewshot_seg.synth.objects`.
"""

from __future__ import annotations

import numpy as np

from fewshot_seg.synth.biomes import Biome
from fewshot_seg.synth.noise import stream
from fewshot_seg.synth.objects import (
    Scatter,
    add_bushes,
    add_fences,
    add_logs,
    add_rocks,
    add_trees,
)
from fewshot_seg.synth.terrain import add_puddles, add_water_bodies, terrain_fields
from fewshot_seg.synth.world import Trail, World


def generate_world(
    biome: Biome,
    *,
    seed: int,
    x_range: tuple[float, float] = (-30.0, 130.0),
    half_width: float = 45.0,
    trail: Trail | None = None,
    res: float = 0.25,
    clear: list[tuple[float, float, float]] | None = None,
    density: float = 1.0,
) -> World:
    """Generate a world for a biome.

    The terrain (:mod:`fewshot_seg.synth.terrain`), its puddles, the random objects
    (:mod:`fewshot_seg.synth.objects`), then the paper biomes' water bodies and fences.

    Args:
        biome: the preset (object densities, grass cover, relief).
        seed: everything is a function of it.
        x_range: (x_min, x_max) of the terrain (m).
        half_width: the terrain spans y in [-half_width, half_width] (m).
        trail: the trail; by default a gently winding one of the biome's width.
        res: terrain cell size (m).
        clear: (x, y, radius) discs (m) kept free of random objects (scenario set pieces).
        density: multiplies every object density.

    Returns:
        The world, with random bushes, trees, rocks, logs and trail puddles.
    """
    rng = stream(seed, "world")
    if trail is None:
        trail = Trail(
            width=biome.trail_width,
            amplitude=float(rng.uniform(2.0, 6.0)),
            wavelength=float(rng.uniform(60.0, 120.0)),
            phase=float(rng.uniform(0, 2 * np.pi)),
        )
    fields = terrain_fields(
        biome, rng=rng, trail=trail, x_range=x_range, half_width=half_width, res=res
    )
    world = World(
        biome=biome,
        x0=fields.x0,
        y0=fields.y0,
        res=res,
        height=fields.height,
        water=np.full(fields.height.shape, np.nan, np.float32),
        cls=fields.cls,
        shade=fields.shade,
        trail=trail,
        cover=fields.cover,
        edge=fields.edge,
        grass_cut=fields.grass_cut,
    )
    add_puddles(world, rng=rng, fields=fields, x_range=x_range, density=density)
    clear = list(clear or [])
    scatter = Scatter(world, rng, x_range, half_width, density, clear)
    # The order of the draws from the world's stream is part of the seed's meaning.
    for add in (add_bushes, add_trees, add_rocks, add_logs):
        add(world, rng, scatter)
    # The paper biomes' water bodies and man-made obstacles draw from streams of their own,
    # so the older presets (which have none) keep their exact worlds.
    if biome.creeks > 0 or biome.flood > 0:
        add_water_bodies(
            world,
            rng=stream(seed, "world/water"),
            gx=fields.gx,
            gy=fields.gy,
            density=density,
            clear=clear,
        )
    if biome.fences > 0:
        add_fences(
            world, rng=stream(seed, "world/fences"), area=scatter.area * density, clear=clear
        )
    return world
