"""The objects scattered over a generated world: bushes, trees, rocks, logs and fences.

Each kind is placed at a Poisson number of uniform positions per 100 m^2 (the biome's
rate), off the trail and outside a scenario's clear discs, and sized from the biome's
ranges; the primitives are those of :class:`fewshot_seg.synth.world.World`. Every draw
comes from the stream it is given, in a fixed order: the same seed gives the same objects.
"""

from __future__ import annotations

import numpy as np

from fewshot_seg.synth.biomes import DRY_VEG, LOG, LUSH_VEG, OBSTACLE
from fewshot_seg.synth.world import BUSH_POROSITY, World

#: (x, y, radius) discs (m) kept free of random objects.
Clear = list[tuple[float, float, float]]


class Scatter:
    """Uniform positions over the world, off the trail and outside the clear discs.

    Attributes:
        world: the world (its trail).
        rng: the world's stream.
        x_range: (x_min, x_max) of the positions (m).
        half_width: the positions span y in [-half_width, half_width] (m).
        density: multiplies every rate.
        clear: the discs kept free.
    """

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        x_range: tuple[float, float],
        half_width: float,
        density: float,
        clear: Clear,
    ) -> None:
        self.world, self.rng, self.x_range, self.half_width = world, rng, x_range, half_width
        self.density, self.clear = density, clear

    @property
    def area(self) -> float:
        """The world's area in 100 m^2."""
        return (self.x_range[1] - self.x_range[0]) * 2 * self.half_width / 100.0

    def __call__(self, rate: float, margin: float) -> np.ndarray:
        """(N, 2) x, y (m) of a Poisson number (``rate`` per 100 m^2) of positions.

        Positions within ``margin`` m of the trail's edge or inside a clear disc are dropped.
        """
        rng, trail = self.rng, self.world.trail
        n = rng.poisson(rate * self.area * self.density)
        x = rng.uniform(self.x_range[0], self.x_range[1], n)
        y = rng.uniform(-self.half_width, self.half_width, n)
        keep = trail.distance(x, y) > trail.width / 2 + margin
        for cx, cy, cr in self.clear:
            keep &= (x - cx) ** 2 + (y - cy) ** 2 > cr * cr
        return np.c_[x[keep], y[keep]]


def add_bushes(world: World, rng: np.random.Generator, scatter: Scatter) -> None:
    """Bushes: porous ellipsoids, lush or dry by the biome's ``lush_share``."""
    biome = world.biome
    bushes = scatter(biome.bushes, 0.8)
    if len(bushes):
        r = rng.uniform(*biome.bush_size, len(bushes))
        hz = r * rng.uniform(0.6, 1.0, len(bushes))
        z = world.ground_height(bushes[:, 0], bushes[:, 1])
        bush_cls = np.where(rng.random(len(bushes)) < biome.lush_share, LUSH_VEG, DRY_VEG)
        world.add_ellipsoids(
            np.c_[bushes, z + 0.6 * hz],
            np.c_[r, r * rng.uniform(0.8, 1.2, len(r)), hz],
            yaw=rng.uniform(0, np.pi, len(r)),
            cls=bush_cls,
            porosity=BUSH_POROSITY,
            kind="bush",
        )


def add_trees(world: World, rng: np.random.Generator, scatter: Scatter) -> None:
    """Trees: a trunk and a canopy each, lush or dry by the biome's ``lush_share``."""
    biome = world.biome
    trees = scatter(biome.trees, 1.0)
    for x, y in trees:  # tens of trees per world: a loop over objects, not over rays
        th = rng.uniform(*biome.tree_height)
        world.add_tree(
            float(x),
            float(y),
            trunk_height=th,
            trunk_radius=rng.uniform(0.15, 0.35),
            canopy_radius=rng.uniform(1.5, 3.2),
            canopy_offset=(rng.normal(0, 0.4), rng.normal(0, 0.4)),
            cls=LUSH_VEG if rng.random() < biome.lush_share else DRY_VEG,
        )


def add_rocks(world: World, rng: np.random.Generator, scatter: Scatter) -> None:
    """Rocks: solid ellipsoids of class obstacle, partly sunk into the ground."""
    rocks = scatter(world.biome.rocks, 0.5)
    if len(rocks):
        rr = rng.uniform(*world.biome.rock_size, len(rocks))[:, None] * rng.uniform(
            0.7, 1.3, (len(rocks), 3)
        )
        rr[:, 2] *= 0.7
        z = world.ground_height(rocks[:, 0], rocks[:, 1])
        world.add_ellipsoids(
            np.c_[rocks, z + 0.35 * rr[:, 2]],
            rr,
            yaw=rng.uniform(0, np.pi, len(rr)),
            cls=OBSTACLE,
            porosity=0.0,
            kind="rock",
        )


def add_logs(world: World, rng: np.random.Generator, scatter: Scatter) -> None:
    """Fallen logs: long solid ellipsoids of class log."""
    logs = scatter(world.biome.logs, 0.3)
    if len(logs):
        half = rng.uniform(1.0, 2.5, len(logs))
        rad = rng.uniform(0.15, 0.35, len(logs))
        z = world.ground_height(logs[:, 0], logs[:, 1])
        world.add_ellipsoids(
            np.c_[logs, z + 0.6 * rad],
            np.c_[half, rad, rad],
            yaw=rng.uniform(0, np.pi, len(logs)),
            cls=LOG,
            porosity=0.0,
            kind="log",
        )


def add_fences(
    world: World, *, rng: np.random.Generator, area: float, clear: list[tuple[float, float, float]]
) -> None:
    """Fence lines beside the trail (man-made obstacles).

    Posts every 2-3 m joined by two rails, all of class obstacle.

    Args:
        world: the world (its biome gives the rate of fence lines per 100 m^2).
        rng: the stream of the fences.
        area: the world's area in 100 m^2, times the density.
        clear: (x, y, radius) discs kept free (scenario set pieces).
    """
    trail = world.trail
    x_min, x_max, _, _ = world.extent
    for _ in range(rng.poisson(world.biome.fences * area)):  # a few fence lines per world
        start = rng.uniform(x_min + 5, x_max - 25)
        spacing = rng.uniform(2.0, 3.0)
        px = start + spacing * np.arange(int(rng.integers(3, 9)))
        side = rng.choice([-1.0, 1.0])
        offset = side * (trail.width / 2 + rng.uniform(0.8, 4.0))
        py = trail.centre_y(px) + offset / np.cos(trail.heading(px))
        if any(((px - cx) ** 2 + (py - cy) ** 2 < cr * cr).any() for cx, cy, cr in clear):
            continue
        height = rng.uniform(0.9, 1.5)
        world.add_cylinders(
            np.c_[px, py], rng.uniform(0.06, 0.12), height, cls=OBSTACLE, kind="post"
        )
        mid_x, mid_y = (px[1:] + px[:-1]) / 2, (py[1:] + py[:-1]) / 2
        yaw = np.arctan2(py[1:] - py[:-1], px[1:] - px[:-1])
        half = np.hypot(px[1:] - px[:-1], py[1:] - py[:-1]) / 2
        ground = world.ground_height(mid_x, mid_y)
        for level in (0.45, 0.85):
            world.add_ellipsoids(
                np.c_[mid_x, mid_y, ground + level * height],
                np.c_[half, np.full_like(half, 0.05), np.full_like(half, 0.06)],
                yaw=yaw,
                cls=OBSTACLE,
                porosity=0.0,
                kind="rail",
            )
