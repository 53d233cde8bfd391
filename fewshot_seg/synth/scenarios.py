"""Drive scenarios: a world with its set pieces and the vehicle's path through it.

- ``drive``: a plain drive along a winding trail.
- ``popup``: a rock hidden behind a porous bush beside a straight trail. From afar the
  LiDAR reaches the rock through the bush while the camera sees only the bush, so every far
  view labels the rock's voxels vegetation; on approach the rock comes into view (a few
  close views label it obstacle); then the vehicle reverses back to the start and sees it
  from afar, behind the bush, again.
- ``overhang``: tree canopies reaching over the trail above the vehicle's height.
- ``water``: a creek crossing the trail, which the vehicle drives through.

Vehicle frame: x forward, y left, z up (ROS); the origin is on the ground under the rear
axle. The path is a sequence of positions along the trail, one per scan.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.synth.biomes import DRY_VEG, LUSH_VEG, Biome
from fewshot_seg.synth.generate import generate_world
from fewshot_seg.synth.world import Trail, World

SCENARIOS = ("drive", "popup", "overhang", "water")


@dataclass
class Scenario:
    """A world and a drive through it.

    Attributes:
        name: the scenario.
        world: the generated world.
        x: (K,) float64 vehicle x (m) at each scan; the vehicle follows the trail centre
            line (plus ``lateral``) and faces along the trail even when reversing.
        lateral: offset (m, + left) from the trail centre line.
        meta: scenario facts for evaluation (object ids, where the set pieces are).
        reverse_index: first scan index of the reverse (popup), else None.
    """

    name: str
    world: World
    x: np.ndarray
    lateral: float = 0.0
    meta: dict = field(default_factory=dict)
    reverse_index: int | None = None

    def poses(self) -> np.ndarray:
        """(K, 4, 4) float64 vehicle poses ``T_world_vehicle`` at the scans."""
        trail = self.world.trail
        x = self.x
        yaw = trail.heading(x)
        y = trail.centre_y(x) + self.lateral * np.cos(yaw)
        x_pos = x - self.lateral * np.sin(yaw)
        z = self.world.surface_height(x_pos, y).astype(np.float64)
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.tile(np.eye(4), (len(x), 1, 1))
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, :3, 3] = np.c_[x_pos, y, z]
        return T


def _profile(segments: list[tuple[float, float, float]], rate_hz: float) -> np.ndarray:
    """Positions sampled at ``rate_hz`` along segments (x_from, x_to, speed m/s)."""
    out = []
    for start, end, speed in segments:
        step = speed / rate_hz
        n = max(1, int(round(abs(end - start) / step)))
        out.append(np.linspace(start, end, n, endpoint=False))
    return np.concatenate(out)


def make_scenario(name: str, biome: Biome, *, seed: int, rate_hz: float = 5.0) -> Scenario:
    """Build a scenario.

    Args:
        name: one of :data:`SCENARIOS`.
        biome: the biome preset of the world.
        seed: everything is a function of it.
        rate_hz: scan rate; the vehicle's speed is fixed, so this sets the number of scans.

    Raises:
        FewshotError: an unknown scenario name.
    """
    if name not in SCENARIOS:
        raise FewshotError("--scenario", f"unknown {name!r} (known: {', '.join(SCENARIOS)})")
    if not rate_hz > 0:
        raise FewshotError("--rate", "must be a positive number of scans per second")
    builders = {"drive": _drive, "popup": _popup, "overhang": _overhang, "water": _water}
    return builders[name](biome, seed, rate_hz)


def _trail_world(biome: Biome, seed: int, clear: list[tuple[float, float, float]]) -> World:
    """The world of a set-piece scenario: a straight trail, ``clear`` (x, y, radius) kept free."""
    trail = Trail(width=biome.trail_width)
    return generate_world(biome, seed=seed, x_range=(-30.0, 80.0), trail=trail, clear=clear)


def _drive(biome: Biome, seed: int, rate_hz: float) -> Scenario:
    """60 m along the trail at 3 m/s."""
    world = generate_world(biome, seed=seed, x_range=(-30.0, 110.0))
    x = _profile([(0.0, 60.0, 3.0)], rate_hz)
    return Scenario("drive", world, x, meta={"distance_m": 60.0})


def _popup(biome: Biome, seed: int, rate_hz: float) -> Scenario:
    """A rock hidden behind a bush; the vehicle stops before it and backs out."""
    # A boulder 1.2 m tall, 3.2 m off the trail centre, and 2.5 m before it a bush
    # wide and tall enough to hide it from the trail until about 8 m away. The bush
    # is more porous than most, so the far LiDAR beams do reach the rock.
    rock_x, rock_y = 30.0, 3.2
    bush_x = rock_x - 2.5
    clear = [(rock_x - 3.0 * i, rock_y - 0.5, 3.0) for i in range(5)] + [(rock_x, rock_y, 4)]
    world = _trail_world(biome, seed, clear)
    bush = world.add_bush(
        bush_x, rock_y, radii=(1.0, 1.5, 1.2), cls=_bush_class(biome), porosity=0.45
    )
    rock = world.add_rock(rock_x, rock_y, radii=(0.7, 0.7, 0.95), yaw=0.3)
    stop = rock_x - 3.5
    forward = _profile([(0.0, rock_x - 10.0, 3.0), (rock_x - 10.0, stop, 1.0)], rate_hz)
    forward = np.r_[forward, stop]
    dwell = np.full(max(1, int(round(1.0 * rate_hz))), stop)
    # Backing out over its own track: the same positions as on the way in.
    back = forward[::-1][1:]
    x = np.concatenate([forward, dwell, back])
    meta = {
        "hazard": {
            "object_id": rock,
            "class": "obstacle",
            "kind": "rock",
            "centre": world.objects[rock]["centre"],
        },
        "occluder": {
            "object_id": bush,
            "kind": "bush",
            "centre": world.objects[bush]["centre"],
        },
        "stop_x": stop,
    }
    return Scenario("popup", world, x, meta=meta, reverse_index=len(forward) + len(dwell))


def _overhang(biome: Biome, seed: int, rate_hz: float) -> Scenario:
    """Three tree canopies leaning over the trail, clear below 2.6 m."""
    world = _trail_world(biome, seed, [(x, 0.0, 6.0) for x in (18.0, 24.0, 30.0, 36.0)])
    canopies = []
    for i, tx in enumerate((20.0, 26.0, 32.0)):
        side = 1.0 if i % 2 == 0 else -1.0
        ty = side * (biome.trail_width / 2 + 0.9)
        _, canopy = world.add_tree(
            tx,
            ty,
            trunk_height=4.4,
            trunk_radius=0.25,
            canopy_radius=3.0,
            canopy_offset=(0.0, -side * 1.8),
        )
        canopies.append(canopy)
    x = _profile([(0.0, 50.0, 3.0)], rate_hz)
    meta = {
        "overhang": {
            "object_ids": canopies,
            "clearance_m": 4.4 - 0.6 * 3.0,
            "x_range": [17.0, 35.0],
        }
    }
    return Scenario("overhang", world, x, meta=meta)


def _water(biome: Biome, seed: int, rate_hz: float) -> Scenario:
    """A creek across the trail, driven through."""
    world = _trail_world(biome, seed, [(30.0, y, 4.0) for y in (-4.0, 0.0, 4.0)])
    gx, _ = world.grid_xy()
    creek_x = 30.0
    mask = np.exp(-(((gx - creek_x) / 2.2) ** 2)).astype(np.float32)
    world.carve_water(mask, 0.55, 0.25)
    x = _profile([(0.0, 50.0, 2.5)], rate_hz)
    meta = {"creek": {"x": creek_x, "width_m": 4.4}}
    return Scenario("water", world, x, meta=meta)


def _bush_class(biome: Biome) -> int:
    return LUSH_VEG if biome.lush_share >= 0.5 else DRY_VEG
