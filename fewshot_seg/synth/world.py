"""The procedural off-road world: a terrain height field with trails, grass and water, and
solid or porous primitives (bushes, tree trunks and canopies, logs, rocks) on it.

Frames and units: the world frame is x east / y north / z up, in metres. The terrain is a
regular grid of ``res`` metres starting at ``(x0, y0)``; every surface carries an ours10 class
(:mod:`fewshot_seg.synth.biomes`). Objects are

- ellipsoids (bushes, canopies, rocks, logs), stored as centre + the 3x3 matrix ``A`` that
  maps world offsets into the unit sphere (``|A (p - c)| = 1`` on the surface), and
- vertical capped cylinders (tree trunks).

Porosity is the probability that a LiDAR ray passes through an object (leaves and twigs
let part of the beam through); cameras see every object as opaque.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from fewshot_seg.synth.biomes import (
    DRY_VEG,
    GRASS,
    GROUND,
    LOG,
    LUSH_VEG,
    OBSTACLE,
    TRAIL,
    TRUNK,
    Biome,
)
from fewshot_seg.synth.noise import fractal_noise, stream

BUSH_POROSITY = 0.3
CANOPY_POROSITY = 0.25


@dataclass(frozen=True)
class Trail:
    """A trail whose centre line is ``y = offset + amplitude * sin(2 pi x / wavelength + phase)``.

    Attributes:
        width: trail width (m).
    """

    width: float = 3.0
    amplitude: float = 0.0
    wavelength: float = 80.0
    phase: float = 0.0
    offset: float = 0.0

    def centre_y(self, x: np.ndarray) -> np.ndarray:
        """(N,) centre-line y (m) at (N,) x (m)."""
        return self.offset + self.amplitude * np.sin(2 * np.pi * x / self.wavelength + self.phase)

    def heading(self, x: np.ndarray) -> np.ndarray:
        """(N,) direction (rad, from +x) of the centre line at (N,) x."""
        k = 2 * np.pi / self.wavelength
        return np.arctan(self.amplitude * k * np.cos(k * x + self.phase))

    def distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Approximate distance (m) of points to the centre line (exact for a straight trail)."""
        return np.abs(y - self.centre_y(x)) * np.cos(self.heading(x))


@dataclass
class World:
    """A generated world (see the module docstring for frames and units).

    Attributes:
        biome: the preset it was made from.
        x0, y0, res: grid origin (m) and cell size (m).
        height: (R, C) float32 terrain (bed) height (m); row = y, column = x.
        water: (R, C) float32 water surface height (m), NaN where there is no water.
        cls: (R, C) uint8 ours10 class of the terrain surface (ground, trail or grass) at the
            grid nodes; between nodes :meth:`surface_class` decides from the smooth fields
            ``cover`` (grass where above ``grass_cut``) and ``edge`` (the trail's ragged edge),
            so class boundaries are smooth curves, not grid steps.
        shade: (R, C) float32 large-scale albedo variation of the terrain (about N(0, 1)).
        trail: the trail.
        ell_centre: (M, 3) float64 ellipsoid centres; ell_A: (M, 3, 3) world -> unit sphere;
        ell_radius: (M,) bounding radius; ell_cls: (M,) uint8 ours10; ell_porosity: (M,);
        ell_id: (M,) int32 object ids.
        cyl_base: (T, 3) trunk base (x, y, z); cyl_radius, cyl_height: (T,); cyl_cls: (T,)
        uint8; cyl_id: (T,) int32.
        objects: object id -> description (kind, class, centre), for scenario metadata.
    """

    biome: Biome
    x0: float
    y0: float
    res: float
    height: np.ndarray
    water: np.ndarray
    cls: np.ndarray
    shade: np.ndarray
    trail: Trail
    cover: np.ndarray | None = None
    edge: np.ndarray | None = None
    grass_cut: float = np.inf
    ell_centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ell_A: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    ell_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ell_cls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    ell_porosity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ell_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    cyl_base: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cyl_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cyl_height: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cyl_cls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    cyl_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    objects: dict[int, dict] = field(default_factory=dict)
    _surface: np.ndarray | None = None
    _max_slope: float = 0.0

    # ---- terrain -------------------------------------------------------------------------

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the terrain grid (m)."""
        rows, cols = self.height.shape
        return self.x0, self.x0 + (cols - 1) * self.res, self.y0, self.y0 + (rows - 1) * self.res

    def surface(self) -> np.ndarray:
        """(R, C) float32 height of the visible surface: the water where there is water."""
        if self._surface is None:
            self._surface = np.fmax(self.height, self.water).astype(np.float32)
            gy, gx = np.gradient(self._surface, self.res)
            # The bound on the surface slope is what makes the ray marcher's steps safe.
            self._max_slope = float(np.sqrt(gx * gx + gy * gy).max()) * 1.05 + 0.02
        return self._surface

    @property
    def max_slope(self) -> float:
        self.surface()
        return self._max_slope

    def invalidate(self) -> None:
        """Forget cached surfaces after editing ``height`` or ``water``."""
        self._surface = None

    def _grid_coords(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.height.shape
        gx = np.clip((np.asarray(x) - self.x0) / self.res, 0, cols - 1.001)
        gy = np.clip((np.asarray(y) - self.y0) / self.res, 0, rows - 1.001)
        return gx, gy

    def _bilinear(self, grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        gx, gy = self._grid_coords(x, y)
        ix, iy = gx.astype(np.int64), gy.astype(np.int64)
        fx, fy = (gx - ix).astype(np.float32), (gy - iy).astype(np.float32)
        top = grid[iy, ix] * (1 - fx) + grid[iy, ix + 1] * fx
        bottom = grid[iy + 1, ix] * (1 - fx) + grid[iy + 1, ix + 1] * fx
        return top * (1 - fy) + bottom * fy

    def surface_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Visible surface height (m, float32) at (N,) x, y, bilinear (clamped at the edge)."""
        return self._bilinear(self.surface(), x, y)

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain (bed) height (m, float32) at (N,) x, y."""
        return self._bilinear(self.height, x, y)

    def surface_normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, 3) float32 unit normals of the visible surface (central differences)."""
        e = self.res
        dzdx = (self.surface_height(x + e, y) - self.surface_height(x - e, y)) / (2 * e)
        dzdy = (self.surface_height(x, y + e) - self.surface_height(x, y - e)) / (2 * e)
        n = np.stack([-dzdx, -dzdy, np.ones_like(dzdx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def surface_class(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) uint8 ours10 class of the surface at x, y: water where water covers the bed."""
        gx, gy = self._grid_coords(x, y)
        ix, iy = np.rint(gx).astype(np.int64), np.rint(gy).astype(np.int64)
        water = self.water[iy, ix] > self.height[iy, ix]
        if self.cover is None or self.edge is None:
            cls = self.cls[iy, ix]
        else:
            cls = np.full(len(np.atleast_1d(x)), GROUND, np.uint8)
            cls[self._bilinear(self.cover, x, y) > self.grass_cut] = GRASS
            on_trail = self.trail.distance(x, y) + self._bilinear(self.edge, x, y)
            cls[on_trail < self.trail.width / 2] = TRAIL
        return np.where(water, np.uint8(8), cls).astype(np.uint8)

    def terrain_shade(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) float32 large-scale albedo variation of the terrain."""
        return self._bilinear(self.shade, x, y)

    # ---- objects --------------------------------------------------------------------------

    def _next_id(self) -> int:
        return max(self.objects, default=-1) + 1

    def add_ellipsoids(
        self,
        centre: np.ndarray,
        radii: np.ndarray,
        yaw: np.ndarray,
        cls: np.ndarray,
        porosity: np.ndarray,
        kind: str,
    ) -> np.ndarray:
        """Add (K,) ellipsoids: centres (K, 3) m, semi-axes (K, 3) m along the object's own
        x, y, z after a rotation by ``yaw`` (rad) about z. Returns their (K,) int32 ids.
        """
        centre = np.atleast_2d(np.asarray(centre, np.float64))
        radii = np.atleast_2d(np.asarray(radii, np.float64))
        k = len(centre)
        yaw = np.broadcast_to(np.asarray(yaw, np.float64), (k,))
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.zeros((k, 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = c, -s, s, c
        rot[:, 2, 2] = 1
        # A = diag(1 / radii) R^T maps a world offset into the unit sphere.
        A = np.transpose(rot, (0, 2, 1)) / radii[:, :, None]
        ids = np.arange(k, dtype=np.int32) + self._next_id()
        cls = np.broadcast_to(np.asarray(cls, np.uint8), (k,))
        self.ell_centre = np.concatenate([self.ell_centre, centre])
        self.ell_A = np.concatenate([self.ell_A, A])
        self.ell_radius = np.concatenate([self.ell_radius, radii.max(axis=1)])
        self.ell_cls = np.concatenate([self.ell_cls, cls])
        self.ell_porosity = np.concatenate(
            [self.ell_porosity, np.broadcast_to(np.asarray(porosity, np.float64), (k,))]
        )
        self.ell_id = np.concatenate([self.ell_id, ids])
        for i, oid in enumerate(ids):
            self.objects[int(oid)] = {
                "kind": kind,
                "class": int(cls[i]),
                "centre": [round(float(v), 3) for v in centre[i]],
                "radii": [round(float(v), 3) for v in radii[i]],
            }
        return ids

    def add_trunks(self, base_xy: np.ndarray, radius: np.ndarray, height: np.ndarray) -> np.ndarray:
        """Add (K,) vertical trunks standing on the terrain at (K, 2) x, y; returns ids."""
        return self.add_cylinders(base_xy, radius, height, TRUNK, "trunk")

    def add_cylinders(
        self, base_xy: np.ndarray, radius: np.ndarray, height: np.ndarray, cls: int, kind: str
    ) -> np.ndarray:
        """Add (K,) vertical solid cylinders (trunks, fence posts) of ours10 class ``cls``
        standing on the terrain at (K, 2) x, y, radius and height in m; returns their ids.
        """
        base_xy = np.atleast_2d(np.asarray(base_xy, np.float64))
        k = len(base_xy)
        z = self.ground_height(base_xy[:, 0], base_xy[:, 1]).astype(np.float64) - 0.2
        ids = np.arange(k, dtype=np.int32) + self._next_id()
        self.cyl_base = np.concatenate([self.cyl_base, np.c_[base_xy, z]])
        self.cyl_radius = np.concatenate([self.cyl_radius, np.broadcast_to(radius, (k,))])
        self.cyl_height = np.concatenate([self.cyl_height, np.broadcast_to(height, (k,)) + 0.2])
        self.cyl_cls = np.concatenate([self.cyl_cls, np.full(k, cls, np.uint8)])
        self.cyl_id = np.concatenate([self.cyl_id, ids])
        for i, oid in enumerate(ids):
            self.objects[int(oid)] = {
                "kind": kind,
                "class": int(cls),
                "centre": [round(float(v), 3) for v in (*base_xy[i], z[i])],
            }
        return ids

    def add_bush(
        self,
        x: float,
        y: float,
        radii: tuple[float, float, float],
        cls: int,
        porosity: float = BUSH_POROSITY,
    ) -> int:
        """One porous bush on the terrain at (x, y), semi-axes ``radii`` (m); returns its id."""
        z = float(self.ground_height(np.array([x]), np.array([y]))[0])
        return int(
            self.add_ellipsoids([[x, y, z + 0.6 * radii[2]]], [radii], 0.0, cls, porosity, "bush")[
                0
            ]
        )

    def add_rock(self, x: float, y: float, radii: tuple[float, float, float], yaw: float) -> int:
        """One rock (solid, class obstacle), a third buried; returns its id."""
        z = float(self.ground_height(np.array([x]), np.array([y]))[0])
        return int(
            self.add_ellipsoids([[x, y, z + 0.35 * radii[2]]], [radii], yaw, OBSTACLE, 0.0, "rock")[
                0
            ]
        )

    def add_tree(
        self,
        x: float,
        y: float,
        trunk_height: float,
        trunk_radius: float,
        canopy_radius: float,
        canopy_offset: tuple[float, float] = (0.0, 0.0),
        cls: int = LUSH_VEG,
    ) -> tuple[int, int]:
        """A trunk and its canopy (offset horizontally: an overhang); returns both ids."""
        trunk = int(self.add_trunks([[x, y]], trunk_radius, trunk_height)[0])
        z = float(self.ground_height(np.array([x]), np.array([y]))[0]) + trunk_height
        canopy = int(
            self.add_ellipsoids(
                [[x + canopy_offset[0], y + canopy_offset[1], z]],
                [[canopy_radius, canopy_radius, canopy_radius * 0.6]],
                0.0,
                cls,
                CANOPY_POROSITY,
                "canopy",
            )[0]
        )
        return trunk, canopy

    def carve_water(self, mask: np.ndarray, depth: np.ndarray | float, level_below: float) -> None:
        """Lower the bed by ``depth`` (m) where ``mask`` (R, C float 0..1) and fill it with
        water up to ``level_below`` metres under the original terrain there.
        """
        original = self.height.copy()
        self.height = (self.height - mask * depth).astype(np.float32)
        level = cv2.GaussianBlur(original, (0, 0), 2.0) - level_below
        wet = (mask > 0.05) & (level > self.height)
        self.water = np.where(wet, np.fmax(self.water, level), self.water).astype(np.float32)
        self.invalidate()

    def grid_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, C) float32 x and y of every grid node."""
        rows, cols = self.height.shape
        x = (self.x0 + np.arange(cols) * self.res).astype(np.float32)
        y = (self.y0 + np.arange(rows) * self.res).astype(np.float32)
        return np.broadcast_to(x[None, :], (rows, cols)), np.broadcast_to(y[:, None], (rows, cols))


def generate_world(
    biome: Biome,
    seed: int,
    x_range: tuple[float, float] = (-30.0, 130.0),
    half_width: float = 45.0,
    trail: Trail | None = None,
    res: float = 0.25,
    clear: list[tuple[float, float, float]] | None = None,
    density: float = 1.0,
) -> World:
    """Generate a world for a biome.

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
    world = World(
        biome=biome,
        x0=x0,
        y0=y0,
        res=res,
        height=height,
        water=np.full(shape, np.nan, np.float32),
        cls=cls,
        shade=shade,
        trail=trail,
        cover=cover,
        edge=edge,
        grass_cut=float(grass_cut),
    )

    # Puddles: shallow depressions on the trail, filled with water.
    length = x_range[1] - x_range[0]
    n_puddles = rng.poisson(biome.puddles * length / 100.0 * density)
    if n_puddles:
        px = rng.uniform(x_range[0] + 5, x_range[1] - 5, n_puddles)
        py = trail.centre_y(px) + rng.uniform(-0.3, 0.3, n_puddles) * trail.width
        pr = rng.uniform(0.6, 1.6, n_puddles)
        mask = np.zeros(shape, np.float32)
        for x, y, r in zip(px, py, pr, strict=True):  # a handful of puddles, not per pixel
            d2 = ((gx - x) ** 2 + (gy - y) ** 2) / (r * r)
            mask = np.maximum(mask, np.exp(-d2 * 2.0))
        world.carve_water(mask, 0.25, 0.05)

    area = length * 2 * half_width / 100.0
    clear = list(clear or [])

    def scatter(rate: float, margin: float) -> np.ndarray:
        n = rng.poisson(rate * area * density)
        x = rng.uniform(x_range[0], x_range[1], n)
        y = rng.uniform(-half_width, half_width, n)
        keep = trail.distance(x, y) > trail.width / 2 + margin
        for cx, cy, cr in clear:
            keep &= (x - cx) ** 2 + (y - cy) ** 2 > cr * cr
        return np.c_[x[keep], y[keep]]

    lush = biome.lush_share
    bushes = scatter(biome.bushes, 0.8)
    if len(bushes):
        r = rng.uniform(*biome.bush_size, len(bushes))
        hz = r * rng.uniform(0.6, 1.0, len(bushes))
        z = world.ground_height(bushes[:, 0], bushes[:, 1])
        bush_cls = np.where(rng.random(len(bushes)) < lush, LUSH_VEG, DRY_VEG)
        world.add_ellipsoids(
            np.c_[bushes, z + 0.6 * hz],
            np.c_[r, r * rng.uniform(0.8, 1.2, len(r)), hz],
            rng.uniform(0, np.pi, len(r)),
            bush_cls,
            BUSH_POROSITY,
            "bush",
        )
    trees = scatter(biome.trees, 1.0)
    for x, y in trees:  # tens of trees per world: a loop over objects, not over rays
        th = rng.uniform(*biome.tree_height)
        world.add_tree(
            float(x),
            float(y),
            th,
            rng.uniform(0.15, 0.35),
            rng.uniform(1.5, 3.2),
            (rng.normal(0, 0.4), rng.normal(0, 0.4)),
            LUSH_VEG if rng.random() < lush else DRY_VEG,
        )
    rocks = scatter(biome.rocks, 0.5)
    if len(rocks):
        rr = rng.uniform(*biome.rock_size, len(rocks))[:, None] * rng.uniform(
            0.7, 1.3, (len(rocks), 3)
        )
        rr[:, 2] *= 0.7
        z = world.ground_height(rocks[:, 0], rocks[:, 1])
        world.add_ellipsoids(
            np.c_[rocks, z + 0.35 * rr[:, 2]],
            rr,
            rng.uniform(0, np.pi, len(rr)),
            OBSTACLE,
            0.0,
            "rock",
        )
    logs = scatter(biome.logs, 0.3)
    if len(logs):
        half = rng.uniform(1.0, 2.5, len(logs))
        rad = rng.uniform(0.15, 0.35, len(logs))
        z = world.ground_height(logs[:, 0], logs[:, 1])
        world.add_ellipsoids(
            np.c_[logs, z + 0.6 * rad],
            np.c_[half, rad, rad],
            rng.uniform(0, np.pi, len(logs)),
            LOG,
            0.0,
            "log",
        )
    # The paper biomes' water bodies and man-made obstacles draw from streams of their own,
    # so the older presets (which have none) keep their exact worlds.
    if biome.creeks > 0 or biome.flood > 0:
        _add_water_bodies(world, stream(seed, "world/water"), gx, gy, density, clear)
    if biome.fences > 0:
        _add_fences(world, stream(seed, "world/fences"), area * density, clear)
    return world


def _add_water_bodies(
    world: World,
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
        gx, gy: (R, C) float32 x and y (m) of the grid nodes.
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
        # Standing water over the lowest share ``flood`` of a smooth field: flooded flats
        # that may reach over the trail (a water crossing).
        low = fractal_noise(rng, gx.shape, cell=8.0 / world.res, octaves=3)
        cut = np.quantile(low, biome.flood)
        flooded = np.clip((cut - low) * 4.0 + 0.5, 0, 1).astype(np.float32)
        world.carve_water(flooded * dry, 0.3, 0.1)


def _add_fences(
    world: World, rng: np.random.Generator, area: float, clear: list[tuple[float, float, float]]
) -> None:
    """Fence lines beside the trail (man-made obstacles): posts every 2-3 m joined by two
    rails, all of class obstacle.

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
        world.add_cylinders(np.c_[px, py], rng.uniform(0.06, 0.12), height, OBSTACLE, "post")
        mid_x, mid_y = (px[1:] + px[:-1]) / 2, (py[1:] + py[:-1]) / 2
        yaw = np.arctan2(py[1:] - py[:-1], px[1:] - px[:-1])
        half = np.hypot(px[1:] - px[:-1], py[1:] - py[:-1]) / 2
        ground = world.ground_height(mid_x, mid_y)
        for level in (0.45, 0.85):
            world.add_ellipsoids(
                np.c_[mid_x, mid_y, ground + level * height],
                np.c_[half, np.full_like(half, 0.05), np.full_like(half, 0.06)],
                yaw,
                OBSTACLE,
                0.0,
                "rail",
            )
