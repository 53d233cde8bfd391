"""The terrain of a generated world: the height field, its surface classes and its water.

The terrain is a regular grid (``res`` metres, x east / y north, z up; see
:mod:`fewshot_seg.synth.world`) of relief noise, graded along the trail, with grass where a
cover field is high and water carved into puddles on the trail, creeks across it and
flooded low ground. Every draw comes from the stream it is given, in a fixed order: the
same seed gives the same terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fewshot_seg.synth.biomes import GRASS, GROUND, TRAIL, Biome
from fewshot_seg.synth.noise import fractal_noise
from fewshot_seg.synth.world import Trail, World

#: A flooding biome keeps its ``flood`` share of the land within this distance (m) of the
#: trail under water: the land its views (mostly on the trail, pitched down) and drives see.
FLOOD_CORRIDOR_M = 6.0


@dataclass
class TerrainFields:
    """The grids of a world's terrain, (R, C) each (row = y, column = x).

    Attributes:
        x0: x (m) of the first column.
        y0: y (m) of the first row.
        gx: float32 x (m) of the grid nodes.
        gy: float32 y (m) of the grid nodes.
        height: float32 terrain height (m).
        cls: uint8 surface class (ours10: ground, grass or trail).
        shade: float32 brightness noise of the terrain's texture.
        cover: float32 grass-cover field (grass where it exceeds ``grass_cut``).
        edge: float32 noise of the trail's edge (m).
        grass_cut: the cover threshold of grass (inf: no grass).
    """

    x0: float
    y0: float
    gx: np.ndarray
    gy: np.ndarray
    height: np.ndarray
    cls: np.ndarray
    shade: np.ndarray
    cover: np.ndarray
    edge: np.ndarray
    grass_cut: float


def terrain_fields(
    biome: Biome,
    *,
    rng: np.random.Generator,
    trail: Trail,
    x_range: tuple[float, float],
    half_width: float,
    res: float,
) -> TerrainFields:
    """The height field and surface classes of a world (before any water).

    Args:
        biome: the preset (relief, grass cover).
        rng: the world's stream (drawn from in a fixed order).
        trail: the trail graded into the terrain.
        x_range: (x_min, x_max) of the terrain (m).
        half_width: the terrain spans y in [-half_width, half_width] (m).
        res: terrain cell size (m).
    """
    cols = int(round((x_range[1] - x_range[0]) / res)) + 1
    rows = int(round(2 * half_width / res)) + 1
    shape = (rows, cols)
    x0, y0 = float(x_range[0]), -float(half_width)
    xs = (x0 + np.arange(cols) * res).astype(np.float32)
    ys = (y0 + np.arange(rows) * res).astype(np.float32)
    gx, gy = np.meshgrid(xs, ys)
    relief = biome.relief * fractal_noise(rng, shape, cell=30.0 / res, octaves=3)
    relief += 0.08 * fractal_noise(rng, shape, cell=1.5 / res, octaves=2)
    dist = trail.distance(gx, gy)
    # The trail is a graded strip: the terrain there is the heavily smoothed relief.
    graded = cv2.GaussianBlur(relief, (0, 0), 6.0 / res)
    blend = np.clip((dist - trail.width / 2) / 3.0, 0, 1)
    blend = blend * blend * (3 - 2 * blend)
    height = (graded * (1 - blend) + relief * blend).astype(np.float32)

    edge = 0.25 * fractal_noise(rng, shape, cell=2.0 / res, octaves=2)
    on_trail = dist + edge < trail.width / 2
    cover = fractal_noise(rng, shape, cell=6.0 / res, octaves=3)
    grass_cut = np.quantile(cover, 1 - biome.grass_cover) if biome.grass_cover > 0 else np.inf
    cls = np.full(shape, GROUND, np.uint8)
    cls[cover > grass_cut] = GRASS
    cls[on_trail] = TRAIL
    shade = fractal_noise(rng, shape, cell=4.0 / res, octaves=3)
    return TerrainFields(x0, y0, gx, gy, height, cls, shade, cover, edge, float(grass_cut))


def add_puddles(
    world: World,
    *,
    rng: np.random.Generator,
    fields: TerrainFields,
    x_range: tuple[float, float],
    density: float,
) -> None:
    """Puddles: shallow depressions on the trail, filled with water.

    Args:
        world: the world to carve (its biome gives the rate per 100 m of trail).
        rng: the world's stream.
        fields: the terrain's grids (node coordinates).
        x_range: (x_min, x_max) of the terrain (m).
        density: multiplies the number of puddles.
    """
    biome, trail, gx, gy = world.biome, world.trail, fields.gx, fields.gy
    length = x_range[1] - x_range[0]
    n_puddles = rng.poisson(biome.puddles * length / 100.0 * density)
    if n_puddles:
        px = rng.uniform(x_range[0] + 5, x_range[1] - 5, n_puddles)
        py = trail.centre_y(px) + rng.uniform(-0.3, 0.3, n_puddles) * trail.width
        pr = rng.uniform(0.6, 1.6, n_puddles)
        mask = np.zeros(gx.shape, np.float32)
        for x, y, r in zip(px, py, pr, strict=True):  # a handful of puddles, not per pixel
            d2 = ((gx - x) ** 2 + (gy - y) ** 2) / (r * r)
            mask = np.maximum(mask, np.exp(-d2 * 2.0))
        world.carve_water(mask, 0.25, 0.05)


def add_water_bodies(
    world: World,
    *,
    rng: np.random.Generator,
    gx: np.ndarray,
    gy: np.ndarray,
    density: float,
    clear: list[tuple[float, float, float]],
) -> None:
    """Creeks (winding channels at any angle to the trail) and flooded low ground.

    Args:
        world: the world to carve (its biome gives the rates).
        rng: the stream of the water bodies.
        gx: (R, C) float32 x (m) of the grid nodes.
        gy: (R, C) float32 y (m) of the grid nodes.
        density: multiplies the number of creeks.
        clear: (x, y, radius) discs kept dry (a scenario's set pieces stand on land).
    """
    dry = np.ones(gx.shape, np.float32)
    for cx, cy, cr in clear:  # a few discs
        dry[(gx - cx) ** 2 + (gy - cy) ** 2 < (cr + 2.0) ** 2] = 0.0
    biome = world.biome
    x_min, x_max, y_min, y_max = world.extent
    # A fixed number per length (not a Poisson count): the water share of a biome should
    # not swing from world to world.
    n_creeks = int(round(biome.creeks * (x_max - x_min) / 100.0 * density))
    mask = np.zeros(gx.shape, np.float32)
    for _ in range(n_creeks):  # a few creeks per world: a loop over channels, not pixels
        angle = rng.uniform(-1.2, 1.2)  # radians from the y axis: the creek crosses the trail
        cx = rng.uniform(x_min + 10, x_max - 10)
        cy = float(world.trail.centre_y(np.array([cx]))[0])
        along = (gx - cx) * np.sin(angle) + (gy - cy) * np.cos(angle)
        across = (gx - cx) * np.cos(angle) - (gy - cy) * np.sin(angle)
        meander = rng.uniform(1.0, 4.0) * np.sin(2 * np.pi * along / rng.uniform(15, 40))
        half = rng.uniform(*biome.creek_width) / 2
        d = np.abs(across - meander) / half
        mask = np.maximum(mask, np.clip(1.3 - d, 0, 1))
    if n_creeks:
        world.carve_water(mask * dry, 0.6, 0.15)
    if biome.flood > 0:
        # Flooded flats: standing water over the lowest dry land, until the biome's
        # ``flood`` share of the land near the trail is under water, creeks and puddles
        # included (a water crossing may reach over the trail). Flooding a fixed share of
        # the whole field instead left the trail dry in one world and flooded in the next
        # (from 31 % to 62 % of the land within 3 m of it), and a 100-image dataset's water
        # share of the labels swung by 10 points between seeds (docs/synth.md).
        low = fractal_noise(rng, gx.shape, cell=8.0 / world.res, octaves=3)
        near = world.trail.distance(gx, gy) < FLOOD_CORRIDOR_M
        wet = np.isfinite(world.water) & (world.water > world.height)
        wet_share = float(wet[near].mean()) if near.any() else 1.0
        land = near & ~wet
        if wet_share < biome.flood and land.any():
            cut = np.quantile(low[land], (biome.flood - wet_share) / (1.0 - wet_share))
            flooded = np.clip((cut - low) * 4.0 + 0.5, 0, 1).astype(np.float32)
            world.carve_water(flooded * dry, 0.3, 0.1)
