"""Vectorised ray casting against the world, shared by the cameras and the LiDAR.

All rays of one call start at one origin (a camera centre or the LiDAR's optical centre).
Objects are tested in two steps: rays are sorted into direction bins and each object's
bounding sphere covers a rectangle of bins, which gives candidate (ray, object) pairs; exact
intersections are then computed for those pairs only. The terrain is intersected by marching
along each ray with steps that are safe for the surface's largest slope, on the still-active
rays only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from fewshot_seg.synth.biomes import SKY
from fewshot_seg.synth.world import World


@dataclass
class RayHits:
    """First surfaces hit by (N,) rays.

    Attributes:
        t: (N,) float32 distance along the ray (m); inf where nothing is hit.
        cls: (N,) uint8 ours10 class; sky where nothing is hit.
        obj: (N,) int32 object id; -1 for terrain, water and sky.
        normal: (N, 3) float32 unit surface normal (zero where nothing is hit).
        point: (N, 3) float32 hit point in the world (m); NaN where nothing is hit.
    """

    t: np.ndarray
    cls: np.ndarray
    obj: np.ndarray
    normal: np.ndarray
    point: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(N,) bool: the ray hit something."""
        return np.isfinite(self.t)


class _RayBins:
    """Rays of one origin sorted into a grid of (elevation, azimuth) bins of ``size`` rad."""

    def __init__(self, dirs: np.ndarray, size: float = np.radians(1.0)) -> None:
        self.size = size
        self.n_az = int(np.ceil(2 * np.pi / size))
        self.n_el = int(np.ceil(np.pi / size))
        az = np.arctan2(dirs[:, 1], dirs[:, 0]) + np.pi
        el = np.arcsin(np.clip(dirs[:, 2], -1, 1)) + np.pi / 2
        ia = np.minimum((az / size).astype(np.int64), self.n_az - 1)
        ie = np.minimum((el / size).astype(np.int64), self.n_el - 1)
        bins = ie * self.n_az + ia
        self.order = np.argsort(bins, kind="stable")
        self.counts = np.bincount(bins, minlength=self.n_az * self.n_el)
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])


def _expand(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For sizes (K,): (sum,) owner index and (sum,) position within the owner's run."""
    owner = np.repeat(np.arange(len(sizes)), sizes)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return owner, np.arange(int(sizes.sum())) - np.repeat(offsets, sizes)


def _candidates(origin, bins, centres, radii, max_range, view):
    """(ray, object) index pairs whose ray may pass within the object's bounding sphere.

    Each object covers a rectangle of direction bins (its angular radius, padded by a bin);
    the pairs are those rectangles' rays, enumerated without a Python loop.
    """
    offset = centres - origin
    dist = np.linalg.norm(offset, axis=1)
    near = dist - radii < max_range
    if view is not None:
        # Objects wholly outside the cone that holds every ray cannot be hit.
        axis, half_angle = view
        cos_axis = offset @ axis / np.maximum(dist, 1e-9)
        spread = np.arcsin(np.clip(radii / np.maximum(dist, 1e-9), 0, 1))
        angle = np.arccos(np.clip(cos_axis, -1, 1))
        near &= (angle - spread < half_angle) | (dist <= radii)
    idx = np.flatnonzero(near)
    empty = np.zeros(0, np.int64)
    if len(idx) == 0:
        return empty, empty
    size = bins.size
    d = np.maximum(dist[idx], 1e-9)
    inside = d <= radii[idx] * 1.0001
    spread = np.arcsin(np.clip(radii[idx] / d, 0, 1)) + size
    el_c = np.arcsin(np.clip(offset[idx, 2] / d, -1, 1)) + np.pi / 2
    az_c = np.arctan2(offset[idx, 1], offset[idx, 0]) + np.pi
    el_lo = np.where(inside, 0.0, np.maximum(el_c - spread, 0.0))
    el_hi = np.where(inside, np.pi, np.minimum(el_c + spread, np.pi))
    worst = np.maximum(np.abs(el_lo - np.pi / 2), np.abs(el_hi - np.pi / 2))
    cos_worst = np.cos(np.minimum(worst, np.pi / 2))
    az_half = np.where(cos_worst > 1e-3, spread / np.maximum(cos_worst, 1e-3), np.pi)
    full = inside | (az_half >= np.pi)
    ie0 = np.floor(el_lo / size).astype(np.int64)
    ie1 = np.minimum(np.floor(el_hi / size).astype(np.int64), bins.n_el - 1)
    ia0 = np.where(full, 0, np.floor((az_c - az_half) / size).astype(np.int64))
    n_az = np.where(
        full,
        bins.n_az,
        np.minimum(np.floor((az_c + az_half) / size).astype(np.int64) - ia0 + 1, bins.n_az),
    )
    n_el = ie1 - ie0 + 1
    owner, j = _expand(n_el * n_az)
    bin_id = (ie0[owner] + j // n_az[owner]) * bins.n_az + (
        ia0[owner] + j % n_az[owner]
    ) % bins.n_az
    counts = bins.counts[bin_id]
    pair_owner, k = _expand(counts)
    rays = bins.order[bins.starts[bin_id][pair_owner] + k]
    return rays, idx[owner[pair_owner]]


def _ellipsoid_pairs(world, origin, dirs, ray, obj):
    """Entry distance (M,) float32 of each (ray, ellipsoid) pair; inf for a miss."""
    A = world.ell_A.astype(np.float32)
    # The origin in each object's unit-sphere frame, once per object rather than per pair.
    p_obj = np.matmul(A, (origin - world.ell_centre).astype(np.float32)[:, :, None])[:, :, 0]
    c_obj = (p_obj * p_obj).sum(1) - 1.0
    p = p_obj[obj]
    d = np.matmul(A[obj], dirs[ray][:, :, None])[:, :, 0]
    a = (d * d).sum(1)
    b = (p * d).sum(1)
    disc = b * b - a * c_obj[obj]
    sq = np.sqrt(np.maximum(disc, 0))
    t0 = (-b - sq) / a
    t1 = (-b + sq) / a
    # From inside an ellipsoid (c < 0) the ray meets the far side.
    t = np.where(t0 > 1e-3, t0, t1)
    return np.where((disc >= 0) & (t > 1e-3), t, np.inf)


def _ellipsoid_normals(world, points, obj):
    """(M, 3) float32 outward unit normals of ellipsoids ``obj`` at world ``points``."""
    A = world.ell_A[obj]
    local = np.matmul(A, (points - world.ell_centre[obj])[:, :, None])
    normal = np.matmul(np.transpose(A, (0, 2, 1)), local)[:, :, 0]
    return (normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)).astype(
        np.float32
    )


def _cylinder_pairs(world, origin, dirs, ray, obj):
    """Entry distance (M,) of each (ray, trunk) pair; inf for a miss."""
    base = world.cyl_base[obj]
    r = world.cyl_radius[obj]
    top = base[:, 2] + world.cyl_height[obj]
    d = dirs[ray].astype(np.float64)
    px, py = origin[0] - base[:, 0], origin[1] - base[:, 1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = px * d[:, 0] + py * d[:, 1]
    c = px * px + py * py - r * r
    disc = b * b - a * c
    t_side = (-b - np.sqrt(np.maximum(disc, 0))) / np.maximum(a, 1e-12)
    z_side = origin[2] + t_side * d[:, 2]
    side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 1e-3) & (z_side >= base[:, 2]) & (z_side <= top)
    down = d[:, 2] < -1e-9
    t_cap = np.where(down, (top - origin[2]) / np.where(down, d[:, 2], -1.0), np.inf)
    cx = px + t_cap * d[:, 0]
    cy = py + t_cap * d[:, 1]
    cap_ok = np.isfinite(t_cap) & (t_cap > 1e-3) & (cx * cx + cy * cy <= r * r)
    t = np.where(side_ok, t_side, np.inf)
    return np.where(cap_ok & (t_cap < t), t_cap, t)


def _cylinder_normals(world, points, obj):
    """(M, 3) float32 unit normals of trunks ``obj`` at world ``points`` (side or top cap)."""
    base = world.cyl_base[obj]
    top = base[:, 2] + world.cyl_height[obj]
    normal = np.zeros((len(obj), 3), np.float32)
    normal[:, 0] = points[:, 0] - base[:, 0]
    normal[:, 1] = points[:, 1] - base[:, 1]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    normal[np.abs(points[:, 2] - top) < 1e-3] = (0.0, 0.0, 1.0)
    return normal


def march_terrain(
    world: World,
    origin: np.ndarray,
    dirs: np.ndarray,
    *,
    t_max: np.ndarray,
    max_steps: int = 96,
) -> np.ndarray:
    """Distance (N,) float32 along each ray to the visible terrain surface; inf for a miss.

    A step of ``gap / (slope * horizontal_rate - vertical_rate)`` cannot pass through a
    surface whose slope is at most ``slope``; a small minimum step (growing with distance)
    guarantees progress on grazing rays, and an overshoot is refined by linear interpolation.

    Args:
        world: the world (its surface and slope bound).
        origin: (3,) ray origin (m).
        dirs: (N, 3) unit directions.
        t_max: (N,) farthest distance of interest per ray (m).
        max_steps: iteration cap; rays still marching after it count as misses.
    """
    surface = world.surface()
    d = np.ascontiguousarray(dirs, dtype=np.float32)
    hr = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    rate = world.max_slope * hr - d[:, 2]
    # A ray climbing faster than the steepest slope never meets the terrain once above it.
    start_gap = origin[2] - world.surface_height(np.array([origin[0]]), np.array([origin[1]]))[0]
    active = np.flatnonzero((rate > 0) | (start_gap <= 0))
    f32 = np.float32
    grid = (f32(world.x0), f32(world.y0), f32(world.res))
    return _march(
        surface, grid, np.asarray(origin, f32), d, rate, active, f32(start_gap),
        np.ascontiguousarray(t_max, dtype=f32), f32(np.nanmax(surface)), max_steps,
    )  # fmt: skip


@numba.njit(cache=True)
def _march(surface, grid, origin, d, rate, active, start_gap, tmax, top, max_steps):
    """:func:`march_terrain`'s loop, one ray at a time, in float32 throughout.

    Every operation is the float32 one the vectorised form did (``x0 + t * dx``, the
    bilinear sample of :meth:`World.surface_height`, its clamp at the edge), so the
    distances are the same to the bit; compiled, it skips the temporaries of the active
    rays that made the terrain most of a log's rendering time.
    """
    f32 = np.float32
    x0, y0, res = grid
    rows, cols = surface.shape
    hi_x, hi_y = f32(cols - 1.001), f32(rows - 1.001)
    zero, one, tiny, small = f32(0.0), f32(1.0), f32(1e-9), f32(1e-6)
    base, growth = f32(0.01), f32(0.004)
    out = np.full(len(d), np.inf, np.float32)
    for i in active:
        dx, dy, dz, r = d[i, 0], d[i, 1], d[i, 2], rate[i]
        t = prev_t = f32(0.05)
        prev_gap = start_gap
        for _ in range(max_steps):
            x = origin[0] + t * dx
            y = origin[1] + t * dy
            z = origin[2] + t * dz
            gx = min(max((x - x0) / res, zero), hi_x)
            gy = min(max((y - y0) / res, zero), hi_y)
            ix, iy = int(gx), int(gy)
            fx, fy = gx - f32(ix), gy - f32(iy)
            top_row = surface[iy, ix] * (one - fx) + surface[iy, ix + 1] * fx
            bottom = surface[iy + 1, ix] * (one - fx) + surface[iy + 1, ix + 1] * fx
            gap = z - (top_row * (one - fy) + bottom * fy)
            if gap <= zero:
                # Linear interpolation between the last point above and the first below.
                frac = prev_gap / max(prev_gap - gap, tiny) if prev_gap > gap else zero
                out[i] = prev_t + frac * (t - prev_t)
                break
            step = gap / max(r, small) if r > small else f32(np.inf)
            step = max(step, base + growth * t)
            next_t = t + step
            if next_t > tmax[i] or (z > top and dz >= zero):
                break
            prev_t, prev_gap, t = t, gap, next_t
    for i in range(len(out)):
        if not out[i] <= tmax[i]:
            out[i] = np.inf
    return out


@np.errstate(invalid="ignore", over="ignore", divide="ignore")
def cast_rays(
    world: World,
    origin: np.ndarray,
    dirs: np.ndarray,
    *,
    max_range: float = 80.0,
    porous: np.random.Generator | None = None,
    view: tuple[np.ndarray, float] | None = None,
) -> RayHits:
    """First hits of rays from one origin.

    Args:
        world: the world.
        origin: (3,) float ray origin in the world (m).
        dirs: (N, 3) float32 unit directions in the world.
        max_range: rays end here (m).
        porous: for LiDAR rays, the random stream deciding which rays pass through porous
            objects (each (ray, object) pair passes with the object's porosity); None makes
            every object opaque, as it is for cameras.
        view: (axis (3,) unit vector, half angle in radians) of a cone holding every ray
            (a camera's view), so that objects wholly outside it are not tested; None: no
            such bound.

    Returns:
        :class:`RayHits` for the N rays.
    """
    origin = np.asarray(origin, np.float64)
    dirs = np.ascontiguousarray(dirs, dtype=np.float32)
    n = len(dirs)
    best_t = np.full(n, np.inf)
    best_cls = np.full(n, SKY, np.uint8)
    best_obj = np.full(n, -1, np.int32)
    best_normal = np.zeros((n, 3), np.float32)

    groups = []
    if len(world.ell_centre):
        groups.append(
            (
                world.ell_centre,
                world.ell_radius,
                _ellipsoid_pairs,
                _ellipsoid_normals,
                world.ell_cls,
                world.ell_id,
                world.ell_porosity,
            )
        )
    if len(world.cyl_base):
        centre = world.cyl_base + np.c_[np.zeros((len(world.cyl_base), 2)), world.cyl_height / 2]
        radius = np.sqrt(world.cyl_radius**2 + (world.cyl_height / 2) ** 2)
        groups.append(
            (
                centre,
                radius,
                _cylinder_pairs,
                _cylinder_normals,
                world.cyl_cls,
                world.cyl_id,
                np.zeros(len(world.cyl_base)),
            )
        )
    bins = _RayBins(dirs) if groups else None
    best_group = np.full(n, -1, np.int8)
    best_index = np.zeros(n, np.int64)
    for g, (centres, radii, intersect, _, classes, ids, porosity) in enumerate(groups):
        ray, obj = _candidates(origin, bins, centres, radii, max_range, view)
        if len(ray) == 0:
            continue
        t = intersect(world, origin, dirs, ray, obj)
        if porous is not None:
            passed = porous.random(len(ray)) < porosity[obj]
            t = np.where(passed, np.inf, t)
        hit = np.isfinite(t) & (t < max_range)
        ray, obj, t = ray[hit], obj[hit], t[hit]
        if len(ray) == 0:
            continue
        # Nearest pair per ray: sort by (ray, t) and keep each ray's first.
        order = np.lexsort((t, ray))
        ray, obj, t = ray[order], obj[order], t[order]
        first = np.r_[True, ray[1:] != ray[:-1]]
        ray, obj, t = ray[first], obj[first], t[first]
        better = t < best_t[ray]
        ray, obj, t = ray[better], obj[better], t[better]
        best_t[ray] = t
        best_cls[ray] = classes[obj]
        best_obj[ray] = ids[obj]
        best_group[ray] = g
        best_index[ray] = obj

    t_terrain = march_terrain(world, origin, dirs, t_max=np.minimum(best_t, max_range))
    terrain = t_terrain < best_t
    best_t = np.where(terrain, t_terrain, best_t)
    point = (origin[None, :] + best_t[:, None] * dirs).astype(np.float32)
    for g, group in enumerate(groups):
        sel = np.flatnonzero((best_group == g) & ~terrain)
        if len(sel):
            best_normal[sel] = group[3](world, point[sel].astype(np.float64), best_index[sel])
    idx = np.flatnonzero(terrain)
    if len(idx):
        tx, ty = point[idx, 0], point[idx, 1]
        best_cls[idx] = world.surface_class(tx, ty)
        best_obj[idx] = -1
        best_normal[idx] = world.surface_normal(tx, ty)
    miss = ~np.isfinite(best_t)
    point[miss] = np.nan
    return RayHits(best_t.astype(np.float32), best_cls, best_obj, best_normal, point)
