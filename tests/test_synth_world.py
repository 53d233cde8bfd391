"""The synthetic world: ray casting against known geometry, porosity, biomes, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from fewshot_seg.synth.biomes import LUSH_VEG, OBSTACLE, SKY, TRUNK, WATER, get_biome
from fewshot_seg.synth.camera import PinholeCamera, render, stereo_points
from fewshot_seg.synth.generate import generate_world
from fewshot_seg.synth.lidar import LidarModel, simulate_scan
from fewshot_seg.synth.raycast import cast_rays
from fewshot_seg.synth.segmenter_sim import simulate_semantics
from fewshot_seg.synth.world import Trail, World


def flat_world(height: float = 0.0) -> World:
    """A flat, empty 40 x 40 m world at z = ``height``."""
    shape = (161, 161)
    return World(
        biome=get_biome("grassland"),
        x0=-20.0,
        y0=-20.0,
        res=0.25,
        height=np.full(shape, height, np.float32),
        water=np.full(shape, np.nan, np.float32),
        cls=np.zeros(shape, np.uint8),
        shade=np.zeros(shape, np.float32),
        trail=Trail(),
    )


def unit(v):
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_flat_terrain_hit_distance_is_exact():
    world = flat_world(0.0)
    origin = np.array([0.0, 0.0, 2.0])
    # Rays 10..60 degrees below the horizon meet z = 0 at 2 / sin(angle).
    angles = np.radians(np.linspace(10, 60, 11))
    dirs = unit(np.c_[np.cos(angles), np.zeros_like(angles), -np.sin(angles)])
    hits = cast_rays(world, origin, dirs)
    np.testing.assert_allclose(hits.t, 2.0 / np.sin(angles), rtol=2e-3)
    np.testing.assert_allclose(hits.point[:, 2], 0.0, atol=5e-3)
    np.testing.assert_allclose(hits.normal, np.tile([0, 0, 1.0], (11, 1)), atol=1e-4)
    # Upward rays hit nothing and are sky.
    up = cast_rays(world, origin, unit([[1, 0, 0.2], [0, 1, 1.0]]))
    assert not up.hit.any() and (up.cls == SKY).all()


def test_ellipsoid_and_trunk_are_hit_where_geometry_says():
    world = flat_world(-5.0)
    world.add_ellipsoids(
        [[10.0, 0.0, 0.0]], [[1.0, 2.0, 0.5]], yaw=0.0, cls=OBSTACLE, porosity=0.0, kind="rock"
    )
    world.add_trunks([[0.0, 6.0]], 0.3, 10.0)
    hits = cast_rays(world, np.zeros(3), unit([[1, 0, 0], [0, 1, 0], [1, 0.15, 0]]))
    assert hits.t[0] == pytest.approx(9.0, abs=1e-4)  # front of the x semi-axis
    assert hits.cls[0] == OBSTACLE
    np.testing.assert_allclose(hits.normal[0], [-1, 0, 0], atol=1e-4)
    assert hits.t[1] == pytest.approx(5.7, abs=1e-4)  # trunk surface, radius 0.3 at y = 6
    assert hits.cls[1] == TRUNK
    # Along (1, 0.15, 0): inside the ellipse (x-10)^2 + (y/2)^2 = 1 -> solve for t.
    d = unit([1, 0.15, 0])
    a = d[0] ** 2 + (d[1] / 2) ** 2
    b = -2 * 10 * d[0]
    c = 100 - 1
    t = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert hits.t[2] == pytest.approx(t, abs=1e-3)


def test_porous_objects_pass_the_porosity_share_of_lidar_rays():
    world = flat_world(-50.0)
    world.add_ellipsoids(
        [[5.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]], yaw=0.0, cls=LUSH_VEG, porosity=0.4, kind="bush"
    )
    dirs = unit(
        np.tile([1.0, 0.0, 0.0], (20000, 1)) + np.random.default_rng(0).normal(0, 0.01, (20000, 3))
    )
    camera = cast_rays(world, np.zeros(3), dirs)
    assert (camera.cls == LUSH_VEG).all()  # cameras see porous objects as opaque
    lidar = cast_rays(world, np.zeros(3), dirs, porous=np.random.default_rng(1))
    passed = (lidar.cls != LUSH_VEG).mean()
    assert passed == pytest.approx(0.4, abs=0.02)


def test_generated_world_is_deterministic_and_seed_dependent():
    a = generate_world(get_biome("forest"), seed=5)
    b = generate_world(get_biome("forest"), seed=5)
    c = generate_world(get_biome("forest"), seed=6)
    np.testing.assert_array_equal(a.height, b.height)
    np.testing.assert_array_equal(a.ell_centre, b.ell_centre)
    assert not np.array_equal(a.height, c.height)
    # Objects keep off the trail.
    d = a.trail.distance(a.ell_centre[:, 0], a.ell_centre[:, 1])
    assert (d > a.trail.width / 2).all()


@pytest.mark.parametrize(
    "family",
    [("desert", "grassland", "forest"), ("mojave", "paso_robles", "san_diego", "chaparral")],
)
def test_biomes_differ_in_colour_statistics(family):
    # Within a family of presets (the first three; the paper's four) each biome is a domain
    # shift for the others; across families a desert may look like the Mojave on purpose.
    tables = {name: get_biome(name).albedo_table() for name in family}
    names = list(tables)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            # Mean colour of the terrain and vegetation classes differs by a visible amount.
            assert np.abs(tables[a][:9] - tables[b][:9]).mean() > 0.04, (a, b)
    with pytest.raises(Exception, match="unknown biome"):
        get_biome("moon")


def test_render_and_scan_are_deterministic():
    # Its speed is benchmarks/bench_synth.py's claim (same scene), not a timed test's.
    # The densest vegetation (chaparral's water returns little LiDAR: fewer points).
    world = generate_world(get_biome("san_diego"), seed=0)
    camera = PinholeCamera.from_fov(320, 240, 90)
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    T[:3, 3] = (20.0, float(world.trail.centre_y(np.array([20.0]))[0]), 2.0)
    view = render(world, camera, T, rng=np.random.default_rng(0))
    scan = simulate_scan(world, LidarModel(), T, rng=np.random.default_rng(0))
    again = render(world, camera, T, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(view.rgb, again.rgb)
    np.testing.assert_array_equal(view.label, again.label)
    scan_again = simulate_scan(world, LidarModel(), T, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(scan.points, scan_again.points)
    # Another stream draws other noise: the sameness above is the seed's, not a constant's.
    other = render(world, camera, T, rng=np.random.default_rng(1))
    assert not np.array_equal(view.rgb, other.rgb)
    np.testing.assert_array_equal(view.label, other.label)
    assert view.rgb.shape == (240, 320, 3) and view.label.shape == (240, 320)
    assert len(np.unique(view.label)) >= 4
    assert scan.points.shape[1] == 4 and scan.points.dtype == np.float32
    assert len(scan.points) > 10000


def test_lidar_points_lie_on_the_surfaces_they_report():
    world = flat_world(0.0)
    T = np.eye(4)
    T[2, 3] = 1.9
    scan = simulate_scan(world, LidarModel(azimuth_steps=360), T, rng=np.random.default_rng(0))
    # Only the downward beams hit a flat world, at z = 0 in the world (1.9 below the lidar).
    assert len(scan.points) > 0
    np.testing.assert_allclose(scan.points[:, 2], -1.9, atol=0.08)
    elevations = np.degrees(
        np.arctan2(scan.points[:, 2], np.linalg.norm(scan.points[:, :2], axis=1))
    )
    assert elevations.max() < 0


def test_stereo_has_holes_and_more_noise_on_water():
    depth = np.full((120, 160), 10.0, np.float32)
    label = np.zeros((120, 160), np.uint8)
    label[:, 80:] = WATER
    camera = PinholeCamera.from_fov(160, 120, 90)
    pts = stereo_points(depth, label, camera, rng=np.random.default_rng(0), stride=2)
    left = pts[:, 0] < 0  # the dry half (x < 0 in the camera frame)
    assert left.sum() > 2 * (~left).sum()  # holes on water
    assert pts[~left, 2].std() > 2 * pts[left, 2].std()  # and noisier


def test_simulated_segmenter_errs_more_far_away():
    rng = np.random.default_rng(0)
    label = np.zeros((96, 128), np.uint8)
    label[:, ::16] = 2  # thin vegetation stripes: boundaries everywhere
    label[40:60, 30:90] = 3
    near = simulate_semantics(label, np.full(label.shape, 3.0, np.float32), rng=rng)
    far = simulate_semantics(label, np.full(label.shape, 40.0, np.float32), rng=rng)
    assert near.dtype == np.float16 and near.shape == (6, 96, 128)
    np.testing.assert_allclose(near.astype(np.float32).sum(0), 1.0, atol=5e-3)
    acc_near = (near.argmax(0) == label).mean()
    acc_far = (far.argmax(0) == label).mean()
    assert acc_near > 0.9
    assert acc_far < acc_near - 0.05


def test_rays_that_miss_every_candidate_object_fall_through_to_terrain():
    world = flat_world(0.0)
    # Bounding-sphere candidates that the exact test rejects (the ray passes beside a thin
    # ellipsoid), and an object behind the origin.
    world.add_ellipsoids(
        [[10.0, 0.9, 1.0]], [[1.0, 0.05, 1.0]], yaw=0.0, cls=OBSTACLE, porosity=0.0, kind="rock"
    )
    world.add_ellipsoids(
        [[-10.0, 0.0, 1.0]], [[1.0, 1.0, 1.0]], yaw=0.0, cls=OBSTACLE, porosity=0.0, kind="rock"
    )
    hits = cast_rays(world, np.array([0.0, 0.0, 1.0]), unit([[1, 0, -0.05]]))
    assert hits.obj[0] == -1
    assert hits.t[0] == pytest.approx(1 / np.sin(np.arctan(0.05)), rel=2e-3)


def test_foliage_marks_shrub_surfaces_only():
    """Leaf clumps and shadowed gaps on bushes and canopies; every other pixel is unchanged."""
    import dataclasses

    from fewshot_seg.synth.biomes import DRY_VEG

    world = generate_world(get_biome("san_diego"), seed=0)
    assert world.biome.foliage > 0
    camera = PinholeCamera.from_fov(160, 120, 90)
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    T[:3, 3] = (20.0, float(world.trail.centre_y(np.array([20.0]))[0]), 2.0)
    leafy = render(world, camera, T, rng=np.random.default_rng(0))
    world.biome = dataclasses.replace(world.biome, foliage=0.0)
    plain = render(world, camera, T, rng=np.random.default_rng(0))
    shrub = np.isin(leafy.label, [DRY_VEG, LUSH_VEG]) & (leafy.obj >= 0)
    assert shrub.mean() > 0.05
    np.testing.assert_array_equal(leafy.rgb[~shrub], plain.rgb[~shrub])
    # The gaps: the shrubs' pixels are darker on average and far more varied from one pixel
    # to the next (the cue a model can learn where colour overlaps a rock's).
    grey_leafy = leafy.rgb.astype(np.float32).mean(axis=2)
    grey_plain = plain.rgb.astype(np.float32).mean(axis=2)
    assert grey_leafy[shrub].mean() < grey_plain[shrub].mean()

    def step(grey):  # mean absolute difference to the right-hand neighbour, shrub pairs only
        pair = shrub[:, 1:] & shrub[:, :-1]
        return np.abs(np.diff(grey, axis=1))[pair].mean()

    assert step(grey_leafy) > 1.5 * step(grey_plain)


def test_terrain_march_finds_the_first_crossing_of_a_dense_walk():
    """The compiled march against a walk along each ray in 1 cm steps over the same surface.

    The walk is independent of the marcher's step rule: the first 1 cm sample below the
    bilinear surface brackets the crossing, so the two agree within a step (plus the marcher's
    linear refinement). Rays from 1.5 m above rolling terrain, 2 to 25 degrees down, where a
    forward camera's rays meet the ground. With a step cap that no ray reaches, hits and
    misses are the walk's; at the default cap (96 steps) a few shallow rays over dips run out
    of steps and count as misses, as documented, and never as a wrong distance.
    """
    from fewshot_seg.synth.raycast import march_terrain

    world = generate_world(get_biome("mojave"), seed=3)
    rng = np.random.default_rng(0)
    x, y = 10.0, float(world.trail.centre_y(np.array([10.0]))[0])
    origin = np.array([x, y, float(world.surface_height(np.array([x]), np.array([y]))[0]) + 1.5])
    down = np.radians(rng.uniform(2, 25, 400))
    heading = rng.uniform(-0.6, 0.6, 400)
    flat = np.cos(down)
    dirs = unit(np.c_[flat * np.cos(heading), flat * np.sin(heading), -np.sin(down)])
    steps = np.arange(1, 4001, dtype=np.float32) * np.float32(0.01)  # 1 cm to 40 m
    points = origin.astype(np.float32) + steps[None, :, None] * dirs[:, None, :]
    below = points[..., 2] <= world.surface_height(points[..., 0], points[..., 1])
    walked = np.where(below.any(1), steps[below.argmax(1)], np.inf)
    assert np.isfinite(walked).mean() > 0.7  # most rays meet the ground within 40 m
    uncapped = march_terrain(world, origin, dirs, t_max=np.full(len(dirs), 40.0), max_steps=4000)
    assert np.array_equal(np.isfinite(uncapped), np.isfinite(walked))
    hit = np.isfinite(uncapped)
    assert np.abs(uncapped[hit] - walked[hit]).max() < 0.02
    capped = march_terrain(world, origin, dirs, t_max=np.full(len(dirs), 40.0))
    hit = np.isfinite(capped)
    assert np.array_equal(capped[hit], uncapped[hit])
    assert hit.sum() >= 0.95 * np.isfinite(walked).sum()
