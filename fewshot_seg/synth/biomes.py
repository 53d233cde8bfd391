"""Biome presets: what grows where, and what it looks like.

A biome fixes the densities of the world's objects and, per ours10 class, the colour
statistics of its texture (mean RGB, texture contrast, spatial frequency). The colours differ
between biomes on purpose: a model trained on two biomes meets a domain shift on the third,
which is the situation the paper's few-shot labels are for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fewshot_seg.errors import FewshotError

#: ours10 class indices (configs/ontologies/ours10.yaml), used throughout the generator.
GROUND, TRAIL, GRASS, DRY_VEG, LUSH_VEG, TRUNK, LOG, OBSTACLE, WATER, SKY = range(10)
NUM_OURS10 = 10


@dataclass(frozen=True)
class Appearance:
    """How one class looks in one biome.

    Attributes:
        color: mean RGB (0..255).
        contrast: texture amplitude as a fraction of the colour (0..1).
        frequency: texture frequency (cycles per metre).
        tint: RGB shift applied with the texture (dry patches, moss): the texture is not
            just brighter and darker, it changes hue.
    """

    color: tuple[int, int, int]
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

    def albedo_table(self) -> np.ndarray:
        """(10, 3) float32 mean colour per ours10 class (0..1)."""
        table = np.zeros((NUM_OURS10, 3), dtype=np.float32)
        for cls, look in self.appearance.items():
            table[cls] = np.asarray(look.color, dtype=np.float32) / 255.0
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
    "chaparral": Biome(
        name="chaparral",
        appearance=_looks(
            ground=A((160, 130, 95), 0.15, 0.8, (5, 0, -10)),
            trail=A((190, 165, 130), 0.10, 1.5),
            grass=A((185, 165, 95), 0.25, 2.5, (-10, 10, 0)),
            dry=A((120, 120, 80), 0.35, 3.0, (15, 5, -5)),
            lush=A((70, 95, 55), 0.30, 3.0),
            trunk=A((85, 70, 55), 0.20, 3.0),
            log=A((130, 105, 80), 0.20, 2.0),
            rock=A((150, 145, 135), 0.25, 1.2, (-5, -5, 5)),
            water=A((80, 105, 115), 0.10, 0.4),
        ),
        bushes=3.0,
        trees=0.2,
        rocks=0.6,
        logs=0.05,
        puddles=0.5,
        grass_cover=0.45,
        lush_share=0.4,
        relief=2.0,
        trail_width=2.8,
        bush_size=(0.6, 1.5),
        sky_zenith=(100, 150, 220),
        sky_horizon=(210, 210, 215),
        haze=110.0,
        sun_elevation=55,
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
