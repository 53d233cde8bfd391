"""The terrain under a drive, and the rule that a return standing above it is no surface class.

A camera model at low resolution labels parts of a boulder beside a trail ground or water:
the grey face takes the colour of the trail or of the sky's reflection (the demo's few-shot
model called 4-37 % of a boulder's pixels water and 11-32 % ground at close range,
docs/mapping.md, "Surface classes"). The LiDAR return from that face says otherwise: it
stands above the terrain, and ground and water lie on it. G-VOM, the paper's mapping base,
keeps a ground height under every voxel column for the same reason.

**The terrain** (:class:`TerrainMap`) is the lowest return seen so far in each
``TERRAIN_CELL`` square column, over every scan of the drive up to the current one. One scan
sees less: beside a boulder the ground is hidden from the scan that sees the boulder's face
(by the boulder itself and whatever stands in front of it), while earlier scans saw it from
elsewhere (docs/mapping.md measures both). The grid covers ``TERRAIN_KEEP`` around the
vehicle and follows it, so its memory stays flat on long drives.

**Above the terrain** is the slope-based filter of Vosselman (2000, "Slope based filtering
of laser altimetry data"): a return is terrain unless some lower return nearby lies below it
by more than the terrain could rise in between. The lower returns are the lowest returns of the
3 x 3 columns around the return's own; the terrain may rise at up to ``MAX_SLOPE_DEG`` (30°,
steeper than a vehicle drives). A return whose height over that cone exceeds the map's
``surface_height`` (0.3 m, a step rather than a bump) takes none of the ontology's surface
classes (``surface: true``): their probability is removed and the rest renormalised, so the
return keeps the camera's next most likely class, or no class when nothing is left. Ground
on any slope below 30° stays ground.

Known limit: a LiDAR's mirror returns from below a water surface (real sensors make them)
lower the terrain of their columns, so a bank within a metre of them may lose its ground
class; ``fewshot map --surface-height 0`` turns the rule off.
"""

from __future__ import annotations

import numba
import numpy as np

#: Edge (m) of the square columns whose lowest return stands for the terrain.
TERRAIN_CELL = 0.5
#: The steepest terrain (degrees) the filter allows between two returns.
MAX_SLOPE_DEG = 30.0
#: The terrain is kept this far (m) around the vehicle (a square grid that follows it).
TERRAIN_KEEP = 60.0
#: Returns farther than this (m) are not looked at: a LiDAR's rings lie more than a column
#: apart there, so the ground under them is mostly unknown (and the cone has no bound).
LOOK_REACH = 30.0


@numba.njit(cache=True, nogil=True)
def _window_floor(grid, lo_i, hi_i, lo_j, hi_j):  # pragma: no cover - compiled
    """(R, R) float64: the lowest return's z in the 3 x 3 columns around each (+inf: none).

    Only columns ``lo_i <= i < hi_i``, ``lo_j <= j < hi_j`` are read (the rest stay +inf
    and bound nothing): the square the rule looks at, one column wider.
    """
    size = grid.shape[0]
    floor = np.full((size, size), np.inf)
    for i in range(max(lo_i, 0), min(hi_i, size)):
        for j in range(max(lo_j, 0), min(hi_j, size)):
            z = grid[i, j, 2]
            if z == z:  # not NaN
                for a in range(max(i - 1, 0), min(i + 2, size)):
                    for b in range(max(j - 1, 0), min(j + 2, size)):
                        if z < floor[a, b]:
                            floor[a, b] = z
    return floor


@numba.njit(cache=True, nogil=True)
def _lower(grid, i0, j0, inv_cell, points):  # pragma: no cover - compiled
    """Keep in ``grid`` (R, R, 3) the lowest of ``points`` (N, 3) per column (NaN: none)."""
    size = grid.shape[0]
    for k in range(points.shape[0]):
        i = int(np.floor(points[k, 0] * inv_cell)) - i0
        j = int(np.floor(points[k, 1] * inv_cell)) - j0
        if 0 <= i < size and 0 <= j < size:
            if not grid[i, j, 2] <= points[k, 2]:  # NaN (empty) or higher
                grid[i, j, 0] = points[k, 0]
                grid[i, j, 1] = points[k, 1]
                grid[i, j, 2] = points[k, 2]


@numba.njit(cache=True, inline="always")
def _cone_height(grid, i0, j0, inv_cell, slope, x, y, z):  # pragma: no cover - compiled
    """The height of one point over the slope cones of the 3 x 3 columns around it."""
    size = grid.shape[0]
    ci = int(np.floor(x * inv_cell)) - i0
    cj = int(np.floor(y * inv_cell)) - j0
    best = -np.inf
    for i in range(max(ci - 1, 0), min(ci + 2, size)):
        for j in range(max(cj - 1, 0), min(cj + 2, size)):
            if grid[i, j, 2] == grid[i, j, 2]:  # not NaN: the column has a return
                run = np.sqrt((x - grid[i, j, 0]) ** 2 + (y - grid[i, j, 1]) ** 2)
                best = max(best, z - grid[i, j, 2] - slope * run)
    return best


@numba.njit(cache=True, nogil=True)
def _cone_heights(grid, i0, j0, inv_cell, slope, points):  # pragma: no cover - compiled
    """The heights of :meth:`TerrainMap.heights`."""
    out = np.empty(points.shape[0], np.float32)
    for k in range(points.shape[0]):
        out[k] = _cone_height(
            grid, i0, j0, inv_cell, slope, points[k, 0], points[k, 1], points[k, 2]
        )
    return out


@numba.njit(cache=True, nogil=True)
def _strip_surface(
    grid, floor, i0, j0, inv_cell, slope, height, reach, origin, points, probs, surface
):  # pragma: no cover - compiled
    """:meth:`SurfaceRule.apply` after the terrain update, in one pass over the points."""
    relabelled = 0
    num_classes = probs.shape[1]
    for k in range(points.shape[0]):
        x, y, z = points[k, 0], points[k, 1], points[k, 2]
        d2 = (x - origin[0]) ** 2 + (y - origin[1]) ** 2 + (z - origin[2]) ** 2
        if d2 > reach * reach:
            continue
        # The window's lowest return bounds the cone height from above: most returns (the
        # ground) are answered by it, from an array a sixth of the grid's size.
        ci = int(np.floor(x * inv_cell)) - i0
        cj = int(np.floor(y * inv_cell)) - j0
        if not (0 <= ci < floor.shape[0] and 0 <= cj < floor.shape[1]):
            continue
        if not z - floor[ci, cj] > height:
            continue
        if _cone_height(grid, i0, j0, inv_cell, slope, x, y, z) <= height:
            continue
        # Only the returns above the terrain need their most likely class (for the count).
        best = 0
        measured = True
        for c in range(num_classes):
            if not np.isfinite(probs[k, c]):
                measured = False
                break
            if probs[k, c] > probs[k, best]:
                best = c
        if not measured:
            continue
        total = np.float32(0.0)
        for c in range(num_classes):
            if surface[c]:
                probs[k, c] = 0.0
            else:
                total += probs[k, c]
        if surface[best]:
            relabelled += 1
        for c in range(num_classes):
            probs[k, c] = probs[k, c] / total if total > 0 else np.nan
    return relabelled


class TerrainMap:
    """The lowest return of each column seen so far, around the vehicle.

    A square grid of ``2 ceil(keep / cell) + 1`` columns a side that follows the vehicle
    (re-centred once it has moved a quarter of ``keep``; what leaves the square is
    forgotten), so its memory is fixed: 1.4 MB at the defaults.

    Attributes:
        grid: (R, R, 3) float64 world position (m) of each column's lowest return; NaN rows
            for columns without one.
        corner: (2,) int64 world column index of ``grid[0, 0]`` (column i holds
            ``i * cell <= x < (i + 1) * cell``).
    """

    def __init__(self, cell: float = TERRAIN_CELL, keep: float = TERRAIN_KEEP) -> None:
        self.cell = cell
        self.half = int(np.ceil(keep / cell))
        self.grid = np.full((2 * self.half + 1, 2 * self.half + 1, 3), np.nan)
        self.corner: np.ndarray | None = None

    def _follow(self, origin: np.ndarray) -> np.ndarray:
        """Re-centre the grid on ``origin`` (3,) once it is a quarter of the way to an edge."""
        centre = np.floor(origin[:2] / self.cell).astype(np.int64)
        wanted = centre - self.half
        if self.corner is None:
            self.corner = wanted
            return self.corner
        shift = wanted - self.corner
        if np.abs(shift).max() <= self.half // 4:
            return self.corner
        moved = np.full_like(self.grid, np.nan)
        size = self.grid.shape[0]
        # new[a] = old[a + shift] wherever both lie inside the grid.
        src = [slice(max(0, int(d)), min(size, size + int(d))) for d in shift]
        dst = [slice(max(0, -int(d)), min(size, size - int(d))) for d in shift]
        moved[dst[0], dst[1]] = self.grid[src[0], src[1]]
        self.grid, self.corner = moved, wanted
        return self.corner

    def update(self, points: np.ndarray, origin: np.ndarray) -> None:
        """Add a scan's (N, 3) world returns (m), the vehicle at ``origin`` (3,)."""
        corner = self._follow(np.asarray(origin, dtype=np.float64))
        xyz = np.ascontiguousarray(points, dtype=np.float64)
        _lower(self.grid, int(corner[0]), int(corner[1]), 1.0 / self.cell, xyz)

    def heights(self, points: np.ndarray, max_slope_deg: float = MAX_SLOPE_DEG) -> np.ndarray:
        """How far each of (N, 3) world points (m) stands above the terrain's slope cone.

        The maximum, over the lowest return q of the 3 x 3 columns around the point's own, of
        ``z - z_q - tan(max_slope) |xy - xy_q|``: positive where a lower return nearby lies
        below the point by more than a slope of ``max_slope_deg`` rises in between; -inf
        where no column around has a return (or the point is off the grid).

        Returns:
            (N,) float32 heights (m).
        """
        if self.corner is None or not len(points):
            return np.full(len(points), -np.inf, np.float32)
        xyz = np.ascontiguousarray(points, dtype=np.float64)
        slope = float(np.tan(np.radians(max_slope_deg)))
        i0, j0 = int(self.corner[0]), int(self.corner[1])
        return _cone_heights(self.grid, i0, j0, 1.0 / self.cell, slope, xyz)


class SurfaceRule:
    """Returns standing above the terrain of the drive take no surface class.

    Made once per map (it keeps the drive's :class:`TerrainMap`); :meth:`apply` is called on
    every scan in time order, as the map fuses them.

    Attributes:
        classes: (C,) bool, the ontology's surface classes
            (:attr:`~fewshot_seg.core.ontology.Ontology.surface_classes`).
        height: returns more than this (m) above the terrain are above it.
        reach: only returns within this distance (m) of the scan origin are looked at (the
            map's ``semantic_range``: farther ones carry no class), and never beyond
            ``LOOK_REACH``; None: ``LOOK_REACH``.
        terrain: the drive's terrain so far.
    """

    def __init__(self, classes: np.ndarray, height: float, reach: float | None = None) -> None:
        self.classes, self.height, self.reach = classes, float(height), reach
        self.terrain = TerrainMap()

    @classmethod
    def of(
        cls, classes: np.ndarray, height: float | None, reach: float | None
    ) -> SurfaceRule | None:
        """The rule of a map's settings; None when it is off or the ontology has no surface."""
        if height is None or not classes.any():
            return None
        return cls(classes, float(height), None if reach is None else float(reach))

    def observe(self, points: np.ndarray, origin: np.ndarray) -> None:
        """Add a scan to the terrain without classing it (a scan the caller does not score)."""
        self.terrain.update(points, origin)

    def apply(self, probs: np.ndarray, points: np.ndarray, origin: np.ndarray) -> int:
        """Add the scan to the terrain, then remove the surface classes of its returns above it.

        Args:
            probs: (N, C) float32 class probabilities of the scan's returns (NaN rows: no
                camera measured the return); modified in place.
            points: (N, 3) world points (m) of the same returns.
            origin: (3,) the scan's origin (m).

        Returns:
            How many measured returns lost a surface class as their most likely one.
        """
        self.terrain.update(points, origin)
        if not len(probs) or self.terrain.corner is None:
            return 0
        i0, j0 = int(self.terrain.corner[0]), int(self.terrain.corner[1])
        reach = LOOK_REACH if self.reach is None else min(self.reach, LOOK_REACH)
        # The columns within reach of the origin, and one more on each side for the window.
        span = int(np.ceil(reach / self.terrain.cell)) + 2
        ci = int(np.floor(origin[0] / self.terrain.cell)) - i0
        cj = int(np.floor(origin[1] / self.terrain.cell)) - j0
        floor = _window_floor(self.terrain.grid, ci - span, ci + span + 1, cj - span, cj + span + 1)
        return int(
            _strip_surface(
                self.terrain.grid,
                floor,
                i0,
                j0,
                1.0 / self.terrain.cell,
                float(np.tan(np.radians(MAX_SLOPE_DEG))),
                self.height,
                reach,
                np.asarray(origin, dtype=np.float64),
                np.ascontiguousarray(points, dtype=np.float64),
                probs,
                np.ascontiguousarray(self.classes, dtype=np.bool_),
            )
        )
