"""Camera rendering by ray casting.

RGB, dense ours10 ground truth and depth, and simulated stereo points.

Cameras use OpenCV axes (x right, y down, z forward) and a distortion-free pinhole model, so
the logs' ``dist`` is zero. Colours come from the biome's per-class appearance: a base colour,
a solid texture (the same world point always has the same texture, whatever the view), a
large-scale albedo variation on the terrain, Lambert shading from the sun, and haze towards
the horizon colour with distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.synth.biomes import DRY_VEG, GROUND, LUSH_VEG, NUM_OURS10, SKY, WATER, Biome
from fewshot_seg.synth.noise import solid_texture
from fewshot_seg.synth.raycast import RayHits, cast_rays
from fewshot_seg.synth.world import World

# Directions and phases of the texture sinusoids (fixed: texture is part of the world).
_TEXTURE_WAVES = np.random.default_rng(7).normal(size=(4, 4))
_TEXTURE_WAVES[:, :3] /= np.linalg.norm(_TEXTURE_WAVES[:, :3], axis=1, keepdims=True)
_DETAIL_WAVES = np.random.default_rng(11).normal(size=(3, 4))
_DETAIL_WAVES[:, :3] /= np.linalg.norm(_DETAIL_WAVES[:, :3], axis=1, keepdims=True)
# Directions of the foliage pattern's three sinusoids (see _foliage).
_FOLIAGE_DIRS = np.random.default_rng(17).normal(size=(3, 3)).astype(np.float32)
_FOLIAGE_DIRS /= np.linalg.norm(_FOLIAGE_DIRS, axis=1, keepdims=True)
# Per-object colour variation, indexed by object id: (brightness, r, g, b) in [-1, 1].
_OBJECT_JITTER = np.random.default_rng(13).uniform(-1, 1, size=(4096, 4)).astype(np.float32)


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of a distortion-free pinhole camera.

    Attributes:
        width, height: image size (pixels).
        fx, fy, cx, cy: focal lengths and principal point (pixels; pixel centres at integers).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float = 90.0) -> PinholeCamera:
        """Square pixels, principal point at the centre, horizontal field of view in degrees."""
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2)

    @property
    def K(self) -> list[float]:
        """[fx, fy, cx, cy] as in log.yaml."""
        return [self.fx, self.fy, self.cx, self.cy]

    def rays(self) -> np.ndarray:
        """(H*W, 3) float32 unit ray directions in the camera frame, row-major pixels."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1)
        d = d.reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass
class Render:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8.
        label: (H, W) uint8 ours10 class of the first surface (sky where none).
        depth: (H, W) float32 z depth in the camera frame (m); inf for sky.
        obj: (H, W) int32 object id (-1 terrain / sky).
        distance: (H, W) float32 ray length (m); inf for sky.
    """

    rgb: np.ndarray
    label: np.ndarray
    depth: np.ndarray
    obj: np.ndarray
    distance: np.ndarray


@dataclass(frozen=True)
class Light:
    """The light of one view.

    Attributes:
        exposure: scales the final colour.
        white_balance: (3,) per-channel gain (a warm or cold cast).
        sun_elevation: degrees; None = the biome's.
    """

    exposure: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sun_elevation: float | None = None


def sky_colour(dirs_world: np.ndarray, biome: Biome) -> np.ndarray:
    """(N, 3) float32 sky RGB (0..1) along (N, 3) unit directions.

    A horizon-to-zenith gradient with soft clouds fading towards the horizon.
    """
    horizon = np.asarray(biome.sky_horizon, np.float32) / 255.0
    zenith = np.asarray(biome.sky_zenith, np.float32) / 255.0
    up = np.clip(dirs_world[:, 2], 0, 1) ** 0.6
    sky = horizon * (1 - up[:, None]) + zenith * up[:, None]
    clouds = solid_texture(dirs_world * 0.35, _TEXTURE_WAVES[:2])
    return sky + (0.12 * up * np.clip(clouds, 0, 1))[:, None]


def shade(
    world: World,
    hits: RayHits,
    dirs_world: np.ndarray,
    *,
    biome: Biome,
    exposure: float = 1.0,
    light: Light | None = None,
) -> np.ndarray:
    """(N, 3) float32 RGB (0..1) of (N,) hits seen along (N, 3) ``dirs_world``.

    The sky gradient where nothing is hit. ``exposure`` scales the result (per-frame jitter);
    ``light`` (when given) replaces it with a full per-view light.
    """
    light = light or Light(exposure=exposure)
    albedo = biome.albedo_table()
    contrast = np.zeros(NUM_OURS10, np.float32)
    freq = np.ones(NUM_OURS10, np.float32)
    tint = np.zeros((NUM_OURS10, 3), np.float32)
    for index, look in biome.looks():
        contrast[index], freq[index] = look.contrast, look.frequency
        tint[index] = np.asarray(look.tint, np.float32) / 255.0
    hit = hits.hit
    cls = hits.cls
    pts = np.where(hit[:, None], hits.point, 0).astype(np.float32)
    scaled = pts * freq[cls][:, None]
    tex = 0.7 * solid_texture(scaled, _TEXTURE_WAVES)
    tex += 0.3 * solid_texture(scaled * 3.1, _DETAIL_WAVES)
    terrain = hit & (hits.obj < 0)
    large = np.zeros(len(cls), np.float32)
    if terrain.any():
        large[terrain] = world.terrain_shade(pts[terrain, 0], pts[terrain, 1])
    colour = albedo[cls] * (1 + contrast[cls][:, None] * (tex + 0.5 * large)[:, None])
    colour += tint[cls] * tex[:, None]
    if biome.foliage > 0:
        colour = _foliage(colour, cls, hit & (hits.obj >= 0), pts, biome.foliage)
    water = cls == WATER
    if biome.object_jitter > 0:
        obj = hits.obj >= 0
        jitter = _OBJECT_JITTER[hits.obj[obj] % len(_OBJECT_JITTER)] * biome.object_jitter
        colour[obj] *= (1 + jitter[:, :1]) * (1 + 0.5 * jitter[:, 1:])
    # Smooth fields over water bodies (the same point always gets the same value): how
    # turbid the water is, and how much of the sky it mirrors.
    wpts = pts[water] * 0.12
    if biome.water_mud > 0 and water.any():
        mud = biome.water_mud * np.clip(0.5 + 0.7 * solid_texture(wpts, _DETAIL_WAVES[:2]), 0, 1)
        ground = albedo[GROUND] * (1 + contrast[GROUND] * tex[water])[:, None]
        colour[water] = colour[water] * (1 - mud[:, None]) + ground * mud[:, None]
    el = np.radians(biome.sun_elevation if light.sun_elevation is None else light.sun_elevation)
    sun = np.array([np.cos(el) * 0.6, np.cos(el) * 0.8, np.sin(el)], np.float32)
    lambert = np.clip(hits.normal @ sun, 0, 1)
    irradiance = 0.45 + 0.65 * lambert
    colour = colour * irradiance[:, None]
    horizon = np.asarray(biome.sky_horizon, np.float32) / 255.0
    # Water mirrors the sky (along the reflected ray) as much as it shows its own colour.
    if water.any():
        low, high = biome.water_reflect
        reflect = low + (high - low) * np.clip(
            0.5 + 0.7 * solid_texture(wpts, _TEXTURE_WAVES[:2]), 0, 1
        )
        mirrored = dirs_world[water] * np.array([1, 1, -1], np.float32)
        sky_seen = sky_colour(mirrored, biome)
        colour[water] = colour[water] * (1 - reflect[:, None]) + sky_seen * reflect[:, None]
    haze = 1 - 0.5 ** (np.where(hit, hits.t, 0) / biome.haze)
    colour = colour * (1 - haze[:, None]) + horizon * haze[:, None]
    sky = sky_colour(dirs_world, biome)
    colour[~hit] = sky[~hit]
    colour[cls == SKY] = sky[cls == SKY]
    gain = light.exposure * np.asarray(light.white_balance, np.float32)
    return np.clip(colour * gain, 0, 1)


def _foliage(
    colour: np.ndarray, cls: np.ndarray, on_object: np.ndarray, pts: np.ndarray, strength: float
) -> np.ndarray:
    """Leaf clumps and the shadowed gaps between them on bushes and canopies.

    Rocks and bushes are both ellipsoids here, and their colours overlap on purpose; what
    tells them apart in a real image is the surface: a shrub is clumps of leaves with dark
    gaps (a high-frequency, high-contrast pattern that turns into speckle at range), a rock
    is smooth and shaded as one body. The clumps are about 12 cm across (a product of three
    sinusoids at 4 cycles/m), fixed on the world like every texture.

    Args:
        colour: (N, 3) float32 RGB (0..1), modified in place and returned.
        cls: (N,) ours10 class of each hit.
        on_object: (N,) bool, the hit is on an object (not the terrain).
        pts: (N, 3) float32 hit points (m).
        strength: depth of the gaps (0..1): the darkest gap keeps 1 - strength of the colour.
    """
    leafy = on_object & ((cls == DRY_VEG) | (cls == LUSH_VEG))
    if not leafy.any():
        return colour
    p = pts[leafy] * np.float32(2.5 * 2 * np.pi)
    dirs = _FOLIAGE_DIRS
    clumps = np.sin(p @ dirs[0]) * np.sin(p @ dirs[1]) * np.sin(p @ dirs[2])
    # clumps is in [-1, 1], mostly near 0; the gaps are where it is low.
    lit = np.clip(0.5 + 2.5 * clumps, 0, 1)
    colour[leafy] *= ((1 - strength) + strength * 1.25 * lit)[:, None]
    return colour


def render(
    world: World,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    *,
    rng: np.random.Generator,
    max_range: float = 150.0,
) -> Render:
    """Render a view of the world.

    Args:
        world: the world.
        camera: intrinsics.
        T_world_camera: (4, 4) camera pose in the world (OpenCV axes).
        rng: stream for the exposure jitter and sensor noise of this frame.
        max_range: farther surfaces are sky (m); beyond the LiDAR's range, so no LiDAR
            return lands on a sky pixel for want of camera range.

    Returns:
        :class:`Render` with RGB, ours10 label, depth, object ids and ray lengths.
    """
    rays_cam = camera.rays()
    R = np.asarray(T_world_camera[:3, :3], np.float32)
    dirs = rays_cam @ R.T
    corner = np.array([camera.cx / camera.fx, camera.cy / camera.fy, 1.0])
    half_angle = float(np.arctan(np.linalg.norm(corner[:2]))) + 0.02
    view = (np.asarray(T_world_camera[:3, 2], np.float64), half_angle)
    hits = cast_rays(world, T_world_camera[:3, 3], dirs, max_range=max_range, view=view)
    exposure = float(rng.uniform(0.85, 1.15))
    biome = world.biome
    light = Light(exposure=exposure)
    if biome.light_jitter > 0:
        # Time of day and weather: a warm or cold cast, a higher or lower sun, more or less
        # light, so that one class's colour wanders between views.
        j = biome.light_jitter
        cast = rng.uniform(-1, 1)
        light = Light(
            exposure=exposure * float(1 + 0.5 * j * rng.uniform(-1, 1)),
            white_balance=(1 + 0.25 * j * cast, 1.0, 1 - 0.25 * j * cast),
            sun_elevation=float(np.clip(biome.sun_elevation + 30 * j * rng.uniform(-1, 1), 10, 85)),
        )
    colour = shade(world, hits, dirs, biome=biome, light=light)
    shape = (camera.height, camera.width)
    rgb = colour.reshape(*shape, 3) * 255 + rng.normal(0, 2.5, (*shape, 3))
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    depth = (hits.t * rays_cam[:, 2]).reshape(shape).astype(np.float32)
    return Render(
        rgb=rgb,
        label=hits.cls.reshape(shape),
        depth=depth,
        obj=hits.obj.reshape(shape),
        distance=hits.t.reshape(shape),
    )


def stereo_points(
    depth: np.ndarray,
    label: np.ndarray,
    camera: PinholeCamera,
    *,
    rng: np.random.Generator,
    stride: int = 4,
    baseline: float = 0.3,
    disparity_sigma: float = 0.25,
    max_depth: float = 20.0,
    hole_rate: float = 0.05,
    water_hole_rate: float = 0.6,
) -> np.ndarray:
    """Simulated stereo: points from the true depth with disparity noise and holes.

    The depth error of stereo grows with depth squared (``sigma_z = z^2 sigma_d / (f b)``).
    Water is a poor stereo surface (specular, little texture): most of it is holes and what
    is left is noisier.

    Args:
        depth: (H, W) float32 true z depth (m), inf for sky.
        label: (H, W) uint8 ours10 classes.
        camera: intrinsics of the left camera.
        rng: the frame's stream.
        stride: one point every ``stride`` pixels in each direction.
        baseline: stereo baseline (m).
        disparity_sigma: disparity noise (pixels).
        max_depth: no points beyond (m).
        hole_rate: share of missing points off water.
        water_hole_rate: share of missing points on water.

    Returns:
        (N, 3) float32 points in the camera frame (m).
    """
    z = depth[::stride, ::stride]
    cls = label[::stride, ::stride]
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    water = cls == WATER
    keep = np.isfinite(z) & (z < max_depth) & (cls != SKY)
    holes = rng.random(z.shape) < np.where(water, water_hole_rate, hole_rate)
    keep &= ~holes
    sigma = np.where(water, 3.0, 1.0) * disparity_sigma
    zz = z[keep]
    noisy = zz + rng.standard_normal(zz.shape) * sigma[keep] * zz * zz / (camera.fx * baseline)
    x = (u[keep] - camera.cx) / camera.fx * noisy
    y = (v[keep] - camera.cy) / camera.fy * noisy
    points = np.stack([x, y, noisy], axis=1).astype(np.float32)
    # A matcher reports no disparity rather than a negative or near-zero depth.
    return points[noisy > 0.3]
