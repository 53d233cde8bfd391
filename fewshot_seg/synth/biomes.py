"""Biome presets: what grows where, and what it looks like.

A biome fixes the densities of the world's objects and, per ours10 class, the colour
statistics of its texture (mean RGB, texture contrast, spatial frequency). The colours differ
between biomes on purpose: a model trained on two biomes meets a domain shift on the third,
which is the situation the paper's few-shot labels are for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.core.classes import class_indices
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology

#: The ontology the generator labels in (configs/ontologies/ours10.yaml).
OURS10 = load_ontology("ours10")
#: ours10 class indices, used throughout the generator, read from the ontology's YAML.
GROUND, TRAIL, GRASS, DRY_VEG, LUSH_VEG, TRUNK, LOG, OBSTACLE, WATER, SKY = class_indices(
    OURS10,
    (
        "ground",
        "trail",
        "grass",
        "dry_vegetation",
        "lush_vegetation",
        "trunk",
        "log",
        "obstacle",
        "water",
        "sky",
    ),
)
NUM_OURS10 = OURS10.num_classes


@dataclass(frozen=True)
class Appearance:
    """How one class looks in one biome.

    Attributes:
        colour: mean RGB (0..255).
        contrast: texture amplitude as a fraction of the colour (0..1).
        frequency: texture frequency (cycles per metre).
        tint: RGB shift applied with the texture (dry patches, moss): the texture is not
            just brighter and darker, it changes hue.
    """

    colour: tuple[int, int, int]
    contrast: float = 0.2
    frequency: float = 1.0
    tint: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class Biome:
    """A biome preset.

    Densities are objects per 100 m^2 of the world outside the trail.

    Attributes:
        name: the preset's name.
        appearance: ours10 class index -> :class:`Appearance` (sky is drawn from the sky
            colours instead).
        bushes, trees, rocks, logs: object densities (per 100 m^2).
        puddles: puddles on the trail per 100 m of trail.
        grass_cover: share of the off-trail ground covered by grass (0..1).
        lush_share: share of bushes and canopies that are lush (the rest dry).
        relief: terrain height amplitude (m).
        trail_width: trail width (m).
        bush_size: (min, max) bush radius (m).
        tree_height: (min, max) trunk height to the canopy centre (m).
        sky_zenith, sky_horizon: sky colours (RGB).
        haze: distance (m) at which half the colour is the horizon colour.
        sun_elevation: sun elevation (degrees).
        rock_size: (min, max) mean semi-axis of the random rocks (m).
        fences: fence lines (man-made obstacles: posts and rails) per 100 m^2.
        creeks: creeks (winding water channels across the world) per 100 m of world length.
        creek_width: (min, max) creek width (m).
        flood: share of the land near the trail (within ``terrain.FLOOD_CORRIDOR_M``) under
            water, creeks and puddles included: flooded flats fill the lowest dry ground
            (the whole world's) until it is reached.
        view_pitch: (mean, sd) downward pitch of the dataset's views (degrees).
        object_jitter: per-object colour variation (0..1): each object's brightness and hue
            shift by up to this share, so two rocks of one biome do not look alike.
        light_jitter: per-view variation of the light (0..1): white balance, sun elevation
            and exposure change by up to this share between views.
        water_reflect: (min, max) share of the mirrored sky in the colour of water; it
            varies smoothly over a water body (still water mirrors, rippled water less).
        foliage: (0..1) depth of the shadowed gaps between leaf clumps on bushes and
            canopies (0: plain texture); the surface, not the colour, is what tells a shrub
            from a boulder.
        water_mud: (0..1) how far the water's colour is pulled towards the ground's where it
            is turbid (muddy puddles, flooded ground); varies smoothly over the water.
    """

    name: str
    appearance: dict[int, Appearance]
    bushes: float
    trees: float
    rocks: float
    logs: float
    puddles: float
    grass_cover: float
    lush_share: float
    relief: float = 1.5
    trail_width: float = 3.0
    bush_size: tuple[float, float] = (0.5, 1.3)
    tree_height: tuple[float, float] = (3.5, 6.0)
    sky_zenith: tuple[int, int, int] = (90, 140, 220)
    sky_horizon: tuple[int, int, int] = (190, 210, 235)
    haze: float = 120.0
    sun_elevation: float = 50.0
    rock_size: tuple[float, float] = (0.25, 0.9)
    fences: float = 0.0
    creeks: float = 0.0
    creek_width: tuple[float, float] = (1.5, 4.0)
    flood: float = 0.0
    view_pitch: tuple[float, float] = (6.0, 3.0)
    object_jitter: float = 0.0
    light_jitter: float = 0.0
    water_reflect: tuple[float, float] = (0.4, 0.4)
    water_mud: float = 0.0
    foliage: float = 0.0

    def albedo_table(self) -> np.ndarray:
        """(10, 3) float32 mean colour per ours10 class (0..1)."""
        table = np.zeros((NUM_OURS10, 3), dtype=np.float32)
        for cls, look in self.appearance.items():
            table[cls] = np.asarray(look.colour, dtype=np.float32) / 255.0
        table[SKY] = np.asarray(self.sky_horizon, dtype=np.float32) / 255.0
        return table


def _looks(**kwargs: Appearance) -> dict[int, Appearance]:
    names = {
        "ground": GROUND,
        "trail": TRAIL,
        "grass": GRASS,
        "dry": DRY_VEG,
        "lush": LUSH_VEG,
        "trunk": TRUNK,
        "log": LOG,
        "rock": OBSTACLE,
        "water": WATER,
    }
    return {names[k]: v for k, v in kwargs.items()}


A = Appearance

BIOMES: dict[str, Biome] = {
    "desert": Biome(
        name="desert",
        appearance=_looks(
            ground=A((205, 170, 125), 0.12, 0.6, (10, 5, -10)),
            trail=A((225, 200, 160), 0.08, 1.5),
            grass=A((170, 160, 90), 0.25, 3.0, (15, 10, -5)),
            dry=A((140, 125, 75), 0.30, 2.5, (20, 10, 0)),
            lush=A((95, 115, 60), 0.30, 2.5),
            trunk=A((110, 85, 60), 0.20, 3.0),
            log=A((150, 120, 90), 0.20, 2.0),
            rock=A((165, 95, 65), 0.25, 1.2, (-15, -10, -5)),
            water=A((85, 115, 130), 0.10, 0.4),
        ),
        bushes=1.2,
        trees=0.05,
        rocks=1.0,
        logs=0.03,
        puddles=0.5,
        grass_cover=0.15,
        lush_share=0.1,
        relief=2.5,
        trail_width=3.5,
        bush_size=(0.4, 1.0),
        sky_zenith=(110, 160, 230),
        sky_horizon=(225, 220, 210),
        haze=160.0,
        sun_elevation=65,
    ),
    "grassland": Biome(
        name="grassland",
        appearance=_looks(
            ground=A((140, 110, 70), 0.15, 0.8),
            trail=A((175, 150, 110), 0.10, 1.5),
            grass=A((110, 165, 60), 0.25, 2.0, (20, 10, 0)),
            dry=A((160, 145, 70), 0.30, 2.5),
            lush=A((55, 110, 40), 0.30, 2.0),
            trunk=A((90, 65, 45), 0.20, 3.0),
            log=A((120, 90, 60), 0.20, 2.0),
            rock=A((135, 135, 130), 0.25, 1.2),
            water=A((70, 100, 130), 0.10, 0.4),
        ),
        bushes=0.8,
        trees=0.15,
        rocks=0.4,
        logs=0.05,
        puddles=1.0,
        grass_cover=0.75,
        lush_share=0.7,
        relief=1.5,
        trail_width=3.0,
        sky_zenith=(80, 135, 225),
        sky_horizon=(185, 210, 240),
        haze=140.0,
    ),
    "forest": Biome(
        name="forest",
        appearance=_looks(
            ground=A((95, 75, 50), 0.20, 1.0, (-5, 5, 0)),
            trail=A((135, 110, 80), 0.12, 1.5),
            grass=A((70, 130, 45), 0.25, 2.5),
            dry=A((125, 105, 55), 0.30, 2.5),
            lush=A((35, 85, 35), 0.35, 2.0, (-5, 15, 0)),
            trunk=A((70, 50, 35), 0.25, 3.0),
            log=A((105, 80, 55), 0.25, 2.0, (0, 10, 0)),
            rock=A((115, 115, 110), 0.25, 1.2, (-5, 10, -5)),
            water=A((50, 70, 75), 0.12, 0.4),
        ),
        bushes=1.5,
        trees=1.2,
        rocks=0.5,
        logs=0.4,
        puddles=1.5,
        grass_cover=0.35,
        lush_share=0.9,
        relief=1.8,
        trail_width=2.6,
        tree_height=(4.0, 7.0),
        sky_zenith=(120, 150, 190),
        sky_horizon=(190, 200, 205),
        haze=70.0,
        sun_elevation=40,
    ),
}

#: The paper's Table 2: % of the labelled pixels in each offroad6 class, per biome.
PAPER_COMPOSITION: dict[str, dict[str, float]] = {
    "mojave": dict(ground=55.8, grass=0.0, vegetation=7.5, obstacle=8.4, water=0.0, sky=28.3),
    "paso_robles": dict(ground=20.5, grass=42.4, vegetation=25.6, obstacle=1.7, water=0.0, sky=9.7),
    "san_diego": dict(ground=20.2, grass=32.4, vegetation=44.3, obstacle=0.3, water=0.9, sky=1.9),
    "chaparral": dict(ground=43.6, grass=5.1, vegetation=12.0, obstacle=6.4, water=30.4, sky=2.6),
}

# The four biomes of the paper's Table 2, tuned so that `fewshot sparsify` labels about the
# paper's shares of each class (docs/synth.md has the measured table). Every one varies the
# light between views and the colour between objects, and its obstacles and water come in
# several kinds, so that no class is separable by colour alone.
PAPER_BIOMES: dict[str, Biome] = {
    # Mojave desert: open sand and gravel under a big sky, creosote shrubs, many boulders
    # (some varnished dark, some as pale as the sand), ranch fences; no grass, no water.
    "mojave": Biome(
        name="mojave",
        appearance=_looks(
            ground=A((196, 168, 128), 0.18, 0.6, (12, 6, -10)),
            trail=A((214, 192, 156), 0.10, 1.5, (6, 4, 0)),
            grass=A((170, 160, 100), 0.25, 3.0),
            dry=A((120, 118, 78), 0.35, 2.5, (25, 15, 0)),
            lush=A((92, 108, 62), 0.30, 2.5),
            trunk=A((105, 85, 62), 0.20, 3.0),
            log=A((150, 124, 96), 0.25, 2.0),
            rock=A((150, 112, 86), 0.35, 1.0, (35, 25, 15)),
            water=A((90, 110, 120), 0.10, 0.4),
        ),
        bushes=2.2,
        trees=0.0,
        rocks=4.5,
        logs=0.02,
        puddles=0.0,
        grass_cover=0.0,
        lush_share=0.1,
        relief=2.5,
        trail_width=3.5,
        bush_size=(0.5, 1.4),
        sky_zenith=(105, 155, 225),
        sky_horizon=(222, 218, 208),
        haze=170.0,
        sun_elevation=60,
        rock_size=(0.35, 1.3),
        fences=0.02,
        view_pitch=(19.0, 3.0),
        object_jitter=0.35,
        light_jitter=0.6,
        foliage=0.8,
    ),
    # Paso Robles grassland: rolling golden grass, oaks and shrubs, few rocks, ranch fences.
    "paso_robles": Biome(
        name="paso_robles",
        appearance=_looks(
            ground=A((172, 136, 88), 0.18, 0.8, (8, 4, -6)),
            trail=A((198, 166, 118), 0.10, 1.5),
            grass=A((204, 170, 88), 0.30, 2.5, (-25, 15, 0)),
            dry=A((148, 128, 70), 0.30, 2.5, (15, 10, 0)),
            lush=A((72, 100, 42), 0.30, 2.0, (10, 10, 0)),
            trunk=A((98, 74, 50), 0.20, 3.0),
            log=A((142, 108, 74), 0.20, 2.0),
            rock=A((162, 148, 126), 0.30, 1.2, (10, 5, 0)),
            water=A((80, 100, 110), 0.10, 0.4),
        ),
        bushes=5.5,
        trees=0.8,
        rocks=1.8,
        logs=0.03,
        puddles=0.0,
        grass_cover=0.97,
        lush_share=0.5,
        relief=3.0,
        # 1.2 m, not 1.5: at 1.5 the trail gave the sparse labels 4.1 points more ground and
        # 3.6 less grass than Table 2 (mean of 9 seeds, 100 images at 320x240; docs/synth.md).
        trail_width=1.2,
        sky_zenith=(85, 140, 225),
        sky_horizon=(195, 212, 235),
        haze=140.0,
        sun_elevation=50,
        fences=0.02,
        view_pitch=(26.0, 4.0),
        object_jitter=0.3,
        light_jitter=0.6,
        foliage=0.8,
    ),
    # San Diego grassland: tall grass and dense coastal sage scrub that close the view, a
    # few small rocks and puddles.
    "san_diego": Biome(
        name="san_diego",
        appearance=_looks(
            ground=A((118, 98, 78), 0.18, 0.8, (6, 4, -4)),
            trail=A((150, 130, 104), 0.10, 1.5),
            grass=A((138, 150, 78), 0.30, 2.5, (30, 10, 0)),
            dry=A((100, 104, 70), 0.35, 3.0, (20, 10, 0)),
            lush=A((56, 96, 52), 0.30, 2.5, (10, 15, 5)),
            trunk=A((70, 58, 46), 0.20, 3.0),
            log=A((100, 82, 62), 0.20, 2.0),
            rock=A((112, 110, 104), 0.25, 1.2),
            water=A((70, 86, 90), 0.10, 0.4),
        ),
        bushes=15.0,
        trees=0.3,
        rocks=1.5,
        logs=0.02,
        puddles=4.0,
        grass_cover=0.95,
        lush_share=0.5,
        relief=3.0,
        trail_width=1.0,
        bush_size=(0.8, 1.8),
        sky_zenith=(110, 150, 210),
        sky_horizon=(205, 210, 215),
        haze=100.0,
        sun_elevation=45,
        rock_size=(0.2, 0.5),
        view_pitch=(36.0, 5.0),
        object_jitter=0.3,
        light_jitter=0.6,
        foliage=0.8,
        water_mud=0.5,
        water_reflect=(0.2, 0.6),
    ),
    # Southern California chaparral: creeks, streams and flooded ground in a shrub-covered
    # canyon, boulders and logs along the banks, fences; the view looks down into it.
    "chaparral": Biome(
        name="chaparral",
        appearance=_looks(
            ground=A((150, 128, 100), 0.20, 0.8, (10, 4, -10)),
            trail=A((176, 154, 124), 0.12, 1.5, (6, 4, 0)),
            grass=A((170, 156, 96), 0.25, 2.5, (-10, 10, 0)),
            dry=A((116, 114, 80), 0.35, 3.0, (15, 5, -5)),
            lush=A((70, 94, 58), 0.30, 3.0, (5, 10, 0)),
            trunk=A((84, 70, 56), 0.20, 3.0),
            log=A((122, 100, 78), 0.25, 2.0, (10, 5, 0)),
            rock=A((140, 134, 124), 0.35, 1.2, (20, 12, 4)),
            water=A((92, 104, 104), 0.15, 0.4, (10, 8, 0)),
        ),
        bushes=3.0,
        trees=0.15,
        rocks=4.0,
        logs=0.15,
        puddles=1.0,
        grass_cover=0.12,
        lush_share=0.4,
        relief=3.0,
        trail_width=2.8,
        bush_size=(0.6, 1.5),
        sky_zenith=(100, 150, 220),
        sky_horizon=(210, 210, 215),
        haze=110.0,
        sun_elevation=55,
        rock_size=(0.3, 1.0),
        fences=0.02,
        creeks=3.5,
        creek_width=(2.0, 6.0),
        # 36 % of the land within 6 m of the trail wet: with the creeks and puddles, about
        # Table 2's water share (before, 22 % of the whole field flooded, creeks aside).
        flood=0.36,
        view_pitch=(36.0, 5.0),
        object_jitter=0.35,
        light_jitter=0.6,
        foliage=0.8,
        water_mud=0.6,
        water_reflect=(0.15, 0.7),
    ),
}
BIOMES.update(PAPER_BIOMES)


def get_biome(name: str) -> Biome:
    """The preset called ``name``.

    Raises:
        FewshotError: no such preset (the message lists the presets).
    """
    try:
        return BIOMES[str(name).strip().lower()]
    except KeyError:
        raise FewshotError(
            "--biome", f"unknown biome {name!r} (known: {', '.join(BIOMES)})"
        ) from None
