"""The procedural off-road world: a terrain height field and the primitives on it.

The terrain carries trails, grass and water (:mod:`fewshot_seg.synth.terrain`); on it stand
solid or porous primitives (bushes, tree trunks and canopies, logs, rocks, fences:
:mod:`fewshot_seg.synth.objects`). :func:`fewshot_seg.synth.generate.generate_world` builds
a biome's world from a seed.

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
from numpy.typing import ArrayLike

from fewshot_seg.synth.biomes import GRASS, GROUND, LUSH_VEG, OBSTACLE, TRAIL, TRUNK, Biome

#: The share of LiDAR rays that pass through a bush and through a tree canopy.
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
        """An upper bound of the terrain surface's slope (rise per metre)."""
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
        centre: ArrayLike,
        radii: ArrayLike,
        *,
        yaw: ArrayLike,
        cls: ArrayLike,
        porosity: ArrayLike,
        kind: str,
    ) -> np.ndarray:
        """Add (K,) ellipsoids and return their (K,) int32 ids.

        Centres (K, 3) m, semi-axes (K, 3) m along the object's own x, y, z after a
        rotation by ``yaw`` (rad) about z; ``yaw``, ``cls`` (ours10 index) and ``porosity``
        (0..1) are (K,) or one value for all.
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

    def add_trunks(self, base_xy: ArrayLike, radius: ArrayLike, height: ArrayLike) -> np.ndarray:
        """Add (K,) vertical trunks standing on the terrain at (K, 2) x, y; returns ids."""
        return self.add_cylinders(base_xy, radius, height, cls=TRUNK, kind="trunk")

    def add_cylinders(
        self, base_xy: ArrayLike, radius: ArrayLike, height: ArrayLike, *, cls: int, kind: str
    ) -> np.ndarray:
        """Add (K,) vertical solid cylinders (trunks, fence posts) and return their ids.

        Of ours10 class ``cls``, standing on the terrain at (K, 2) x, y, radius and height
        in m ((K,) or one value for all).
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
        *,
        radii: tuple[float, float, float],
        cls: int,
        porosity: float = BUSH_POROSITY,
    ) -> int:
        """One porous bush on the terrain at (x, y), semi-axes ``radii`` (m); returns its id."""
        z = float(self.ground_height(np.array([x]), np.array([y]))[0])
        return int(
            self.add_ellipsoids(
                [[x, y, z + 0.6 * radii[2]]],
                [radii],
                yaw=0.0,
                cls=cls,
                porosity=porosity,
                kind="bush",
            )[0]
        )

    def add_rock(self, x: float, y: float, *, radii: tuple[float, float, float], yaw: float) -> int:
        """One rock (solid, class obstacle), a third buried; returns its id."""
        z = float(self.ground_height(np.array([x]), np.array([y]))[0])
        return int(
            self.add_ellipsoids(
                [[x, y, z + 0.35 * radii[2]]],
                [radii],
                yaw=yaw,
                cls=OBSTACLE,
                porosity=0.0,
                kind="rock",
            )[0]
        )

    def add_tree(
        self,
        x: float,
        y: float,
        *,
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
                yaw=0.0,
                cls=cls,
                porosity=CANOPY_POROSITY,
                kind="canopy",
            )[0]
        )
        return trunk, canopy

    def carve_water(self, mask: np.ndarray, depth: np.ndarray | float, level_below: float) -> None:
        """Lower the bed by ``depth`` (m) where ``mask`` (R, C float 0..1) and fill it.

        The water reaches up to ``level_below`` metres under the original terrain there.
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
