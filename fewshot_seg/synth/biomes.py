"""Biomes: what grows where, and what it looks like, read from YAML.

A biome fixes the densities of the world's objects and, per ours10 class, the colour
statistics of its texture (mean RGB, texture contrast, spatial frequency). The colours differ
between biomes on purpose: a model trained on two biomes meets a domain shift on the third,
which is the situation the paper's few-shot labels are for.

Biomes are data, not code: each shipped one is ``configs/biomes/<name>.yaml`` (the paper's
four, tuned to its Table 2, and three generic ones), and ``--biome`` takes a name of that
folder or the path of a user's own file. :class:`Biome` is the schema of such a file (every
key, its unit and its range); docs/synth.md, "Biomes", shows how to write one.
"""

from __future__ import annotations

import os
from typing import Annotated, Any

import numpy as np
import pydantic

from fewshot_seg.core.classes import class_indices
from fewshot_seg.core.configs import list_configs, names_a_file, read_yaml_mapping, resolve_config
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.core.schema import Float, validate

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
#: The classes a biome gives an appearance: every ours10 class but the sky, whose colour is
#: the biome's sky gradient (``sky_zenith``, ``sky_horizon``).
TEXTURED_CLASSES = tuple(name for i, name in enumerate(OURS10.classes) if i != SKY)
#: The paper's four biomes in its Table 2's order (the demo's and the composition test's).
PAPER_BIOMES = ("mojave", "paso_robles", "san_diego", "chaparral")

_CONFIG = pydantic.ConfigDict(extra="forbid")
Unit = Annotated[float, pydantic.Field(ge=0.0, le=1.0)]
NonNegative = Annotated[float, pydantic.Field(ge=0.0)]
Positive = Annotated[float, pydantic.Field(gt=0.0)]
Channel = Annotated[int, pydantic.Field(ge=0, le=255)]
Shift = Annotated[int, pydantic.Field(ge=-255, le=255)]
RGB = tuple[Channel, Channel, Channel]


def _ordered(name: str, pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] > pair[1]:
        raise ValueError(f"{name} is (min, max): {pair[0]} > {pair[1]}")
    return pair


@pydantic.dataclasses.dataclass(frozen=True, config=_CONFIG)
class Appearance:
    """How one class looks in one biome.

    Attributes:
        colour: mean RGB (0..255).
        contrast: texture amplitude as a fraction of the colour (0..1).
        frequency: texture frequency (cycles per metre, > 0).
        tint: RGB shift applied with the texture (dry patches, moss): the texture is not
            just brighter and darker, it changes hue (-255..255 per channel).
    """

    colour: RGB
    contrast: Unit = 0.2
    frequency: Positive = 1.0
    tint: tuple[Shift, Shift, Shift] = (0, 0, 0)


@pydantic.dataclasses.dataclass(frozen=True, config=_CONFIG)
class Biome:
    """A biome: the schema of ``configs/biomes/<name>.yaml``.

    Densities are objects per 100 m^2 of the world outside the trail. Pairs written
    ``(min, max)`` must be ordered.

    Attributes:
        name: the biome's name (what ``dataset.yaml`` and ``scenario.yaml`` record).
        appearance: ours10 class name (configs/ontologies/ours10.yaml) -> :class:`Appearance`,
            for every class but the sky (drawn from the sky colours instead).
        bushes, trees, rocks, logs: object densities (per 100 m^2, >= 0).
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
        water_mud: (0..1) how far the water's colour is pulled towards the ground's where it
            is turbid (muddy puddles, flooded ground); varies smoothly over the water.
        foliage: (0..1) depth of the shadowed gaps between leaf clumps on bushes and
            canopies (0: plain texture); the surface, not the colour, is what tells a shrub
            from a boulder.
        paper_composition: for the paper's biomes, its Table 2 row: % of the labelled pixels
            in each offroad6 class, which the biome's sparse labels are tuned to (None for
            any other biome). Not used to render.
    """

    name: Annotated[str, pydantic.Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    appearance: dict[str, Appearance]
    bushes: NonNegative
    trees: NonNegative
    rocks: NonNegative
    logs: NonNegative
    puddles: NonNegative
    grass_cover: Unit
    lush_share: Unit
    relief: NonNegative = 1.5
    trail_width: Positive = 3.0
    bush_size: tuple[Positive, Positive] = (0.5, 1.3)
    tree_height: tuple[Positive, Positive] = (3.5, 6.0)
    sky_zenith: RGB = (90, 140, 220)
    sky_horizon: RGB = (190, 210, 235)
    haze: Positive = 120.0
    sun_elevation: Annotated[Float, pydantic.Field(gt=0.0, le=90.0)] = 50.0
    rock_size: tuple[Positive, Positive] = (0.25, 0.9)
    fences: NonNegative = 0.0
    creeks: NonNegative = 0.0
    creek_width: tuple[Positive, Positive] = (1.5, 4.0)
    flood: Annotated[float, pydantic.Field(ge=0.0, lt=1.0)] = 0.0
    view_pitch: tuple[Float, NonNegative] = (6.0, 3.0)
    object_jitter: Unit = 0.0
    light_jitter: Unit = 0.0
    water_reflect: tuple[Unit, Unit] = (0.4, 0.4)
    water_mud: Unit = 0.0
    foliage: Unit = 0.0
    paper_composition: dict[str, Annotated[float, pydantic.Field(ge=0.0, le=100.0)]] | None = None

    @pydantic.field_validator("appearance")
    @classmethod
    def _every_textured_class(cls, value: dict[str, Appearance]) -> dict[str, Appearance]:
        """Every ours10 class but the sky, once, by its name in the ontology."""
        unknown = [name for name in value if name not in TEXTURED_CLASSES]
        if unknown:
            raise ValueError(
                f"{', '.join(map(repr, unknown))}: no textured ours10 class "
                f"({', '.join(TEXTURED_CLASSES)}; the sky takes sky_zenith and sky_horizon)"
            )
        missing = [name for name in TEXTURED_CLASSES if name not in value]
        if missing:
            raise ValueError(f"no appearance for {', '.join(missing)}")
        # In class order, whatever the file's order.
        return {name: value[name] for name in TEXTURED_CLASSES}

    @pydantic.field_validator(
        "bush_size", "tree_height", "rock_size", "creek_width", "water_reflect"
    )
    @classmethod
    def _min_max(cls, value: tuple[float, float], info: pydantic.ValidationInfo) -> Any:
        return _ordered(str(info.field_name), value)

    @pydantic.field_validator("paper_composition")
    @classmethod
    def _offroad6_shares(cls, value: dict[str, float] | None) -> Any:
        if value is None:
            return value
        known = load_ontology("offroad6").classes
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise ValueError(f"{', '.join(unknown)}: no offroad6 class ({', '.join(known)})")
        if abs(sum(value.values()) - 100.0) > 0.5:
            raise ValueError(f"the shares sum to {sum(value.values()):.1f} %, not 100")
        return value

    def looks(self) -> list[tuple[int, Appearance]]:
        """(ours10 class index, appearance) of every textured class, in class order."""
        return [(OURS10.classes.index(name), look) for name, look in self.appearance.items()]

    def albedo_table(self) -> np.ndarray:
        """(10, 3) float32 mean colour per ours10 class (0..1)."""
        table = np.zeros((NUM_OURS10, 3), dtype=np.float32)
        for cls, look in self.looks():
            table[cls] = np.asarray(look.colour, dtype=np.float32) / 255.0
        table[SKY] = np.asarray(self.sky_horizon, dtype=np.float32) / 255.0
        return table


def shipped_biomes() -> list[str]:
    """Names of the biomes in ``configs/biomes/``."""
    return list_configs("biomes")


_LOADED: dict[tuple[str, int, int], Biome] = {}


def load_biome(path: str | os.PathLike[str]) -> Biome:
    """A biome file, checked against :class:`Biome`.

    Raises:
        FewshotError: at ``path``: unreadable, malformed, or a key that is unknown, missing
            or out of range (named by its dotted path).
    """
    # Parsed and validated once per file version: PyYAML in pure Python took ~20 ms a
    # biome, and a survey or a demo world asks for the same few biomes tens of times. A
    # Biome is frozen, so every caller may share one (as the presets dict of before did).
    try:
        stat = os.stat(path)
    except OSError:
        return validate(Biome, read_yaml_mapping(path), path, kind="biome")  # says what
    key = (os.path.realpath(path), stat.st_mtime_ns, stat.st_size)
    if key not in _LOADED:
        _LOADED[key] = validate(Biome, read_yaml_mapping(path), path, kind="biome")
    return _LOADED[key]


def biome_reference(name_or_path: str | os.PathLike[str]) -> str:
    """``name_or_path`` as :func:`get_biome` takes it: a shipped name in lower case, or a path.

    A reference ending in ``.yaml`` / ``.yml`` or with a folder in it is a file (returned as
    given); anything else is a shipped name (case and surrounding blanks ignored). Code that
    passes a biome on (a survey's segments, a pool's workers) passes this, not the name
    inside a file, which only the file can resolve.

    Raises:
        FewshotError: a name that no shipped biome has (the message lists them).
    """
    text = os.fspath(name_or_path).strip()
    if names_a_file(text):
        return text
    text = text.lower()
    if text not in shipped_biomes():
        raise FewshotError(
            "--biome",
            f"unknown biome {text!r} (known: {', '.join(shipped_biomes())}; "
            "or the path of a biome YAML file)",
        )
    return text


def get_biome(name_or_path: str | os.PathLike[str]) -> Biome:
    """The biome called ``name_or_path`` in configs/biomes/, or the biome file at that path.

    Raises:
        FewshotError: no such biome (the message lists the shipped ones), or a bad file.
    """
    return load_biome(resolve_config("biomes", biome_reference(name_or_path)))


def paper_composition() -> dict[str, dict[str, float]]:
    """The paper's Table 2: % of the labelled pixels in each offroad6 class, per biome.

    Read from the paper biomes' files (``paper_composition``), in :data:`PAPER_BIOMES` order;
    a function, not a constant, so that importing this module reads no file.

    Raises:
        FewshotError: a paper biome's file without its row.
    """
    table: dict[str, dict[str, float]] = {}
    for name in PAPER_BIOMES:
        row = get_biome(name).paper_composition
        if row is None:
            raise FewshotError(f"configs/biomes/{name}.yaml", "paper_composition is missing")
        table[name] = row
    return table
