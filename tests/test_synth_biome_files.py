"""Biomes as data: configs/biomes/<name>.yaml and a user's own biome file (issue 30, item 4)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, assert_one_line_error, run_cli, tree_digest

from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import read_rgb
from fewshot_seg.synth.biomes import (
    PAPER_BIOMES,
    TEXTURED_CLASSES,
    Biome,
    get_biome,
    load_biome,
    paper_composition,
    shipped_biomes,
)

SHIPPED = REPO / "configs" / "biomes"


def _shipped_text(name: str) -> str:
    return (SHIPPED / f"{name}.yaml").read_text()


def test_every_shipped_biome_is_a_file_listing_every_key():
    assert set(shipped_biomes()) == {
        "mojave", "paso_robles", "san_diego", "chaparral", "desert", "grassland", "forest",
    }  # fmt: skip
    keys = {f.name for f in dataclasses.fields(Biome)}
    for name in shipped_biomes():
        data = yaml.safe_load(_shipped_text(name))
        biome = get_biome(name)
        assert biome.name == name
        # Every key written out (no default is relied on), the paper's row only where it is
        # the paper's biome.
        expected = keys if name in PAPER_BIOMES else keys - {"paper_composition"}
        assert set(data) == expected, name
        assert list(data["appearance"]) == list(TEXTURED_CLASSES), name
    assert list(paper_composition()) == list(PAPER_BIOMES)
    for row in paper_composition().values():
        assert set(row) == {"ground", "grass", "vegetation", "obstacle", "water", "sky"}
        assert sum(row.values()) == pytest.approx(100.0, abs=0.5)
    # A name is found whatever its case; a path is read as a file.
    assert get_biome(" Chaparral ") == get_biome(SHIPPED / "chaparral.yaml")


def test_a_users_biome_file_renders_its_colours_on_the_same_worlds(tmp_path):
    """A copy of chaparral.yaml with red rocks: the same worlds and labels, other images."""
    text = _shipped_text("chaparral")
    rock = re.search(r"^  obstacle: .*$", text, re.M)
    assert rock is not None
    red = text.replace(
        rock.group(0),
        "  obstacle:        {colour: [200, 40, 30], contrast: 0.35, frequency: 1.2}",
    )
    own = tmp_path / "mine" / "red_rocks.yaml"
    own.parent.mkdir()
    own.write_text(red)
    before = tree_digest(own.parent)
    args = ["--images", "3", "--size", "64x48", "--seed", "2", "--no-sparse"]
    shipped = run_cli("synth", "dataset", tmp_path / "a", "--biome", "chaparral", *args)
    mine = run_cli("synth", "dataset", tmp_path / "b", "--biome", own, *args)
    assert shipped.code == 0 and mine.code == 0, mine.stderr
    assert tree_digest(own.parent) == before  # the input is not touched
    a, b = read_dataset(tmp_path / "a" / "dense"), read_dataset(tmp_path / "b" / "dense")
    pairs = list(zip(a.samples(), b.samples(), strict=True))
    assert [s.id for s, _ in pairs] == [s.id for _, s in pairs]  # the name seeds the views
    rock_pixels = 0
    for sa, sb in pairs:
        label = a.read_label(sa)
        np.testing.assert_array_equal(label, b.read_label(sb))  # the same world and view
        rock = label == 7  # ours10 obstacle
        rgb_a, rgb_b = read_rgb(sa.image).astype(int), read_rgb(sb.image).astype(int)
        if rock.any():
            rock_pixels += int(rock.sum())
            # Redder on the rocks: the file's colour, not the shipped one.
            red_a = (rgb_a[..., 0] - rgb_a[..., 2])[rock].mean()
            red_b = (rgb_b[..., 0] - rgb_b[..., 2])[rock].mean()
            assert red_b > red_a + 20
    assert rock_pixels > 0


def test_a_survey_takes_a_biome_file_as_its_novel_biome(tmp_path):
    own = tmp_path / "canyon.yaml"
    own.write_text(_shipped_text("chaparral").replace("name: chaparral", "name: canyon"))
    out = tmp_path / "survey"
    result = run_cli(
        "synth", "log", out, "--scenario", "survey", "--biome", "chaparral",
        "--novel-biome", own, "--size", "32x24", "--rate", "0.5", "--azimuth-steps", "60",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    scenario = yaml.safe_load((out / "scenario.yaml").read_text())
    assert (scenario["seen_biome"], scenario["novel_biome"]) == ("chaparral", "canyon")
    assert [s["biome"] for s in scenario["segments"]] == ["chaparral", "chaparral", "canyon"]
    # The same biome twice is refused by name, whether named or given as a file.
    same = tmp_path / "same.yaml"
    same.write_text(_shipped_text("chaparral"))
    again = tmp_path / "again"
    result = run_cli(
        "synth", "log", again, "--scenario", "survey", "--biome", "CHAPARRAL",
        "--novel-biome", same, "--size", "32x24",
    )  # fmt: skip
    assert_one_line_error(result, "--novel-biome", "must differ", "chaparral")
    assert not again.exists()


@pytest.mark.parametrize(
    ("edit", "fragments"),
    [
        (lambda t: t.replace("\nbushes:", "\nbushez:"), ["unknown biome keys: bushez"]),
        (lambda t: re.sub(r"^  water: .*\n", "", t, flags=re.M), ["no appearance for water"]),
        (lambda t: t.replace("\n  water:", "\n  sky:"), ["appearance", "'sky'"]),
        (lambda t: t.replace("bush_size: [0.6, 1.5]", "bush_size: [1.6, 1.5]"), ["bush_size"]),
        (lambda t: t.replace("[140, 134, 124]", "[300, 134, 124]"), ["appearance.obstacle.colour"]),
        (lambda t: t.replace("grass_cover: 0.12", "grass_cover: 1.5"), ["grass_cover"]),
        (lambda t: t.replace("water: 30.4", "water: 40.4"), ["paper_composition", "100"]),
        (lambda t: "- a list\n", ["mapping"]),
    ],
)
def test_a_bad_biome_file_is_one_line_naming_the_key(tmp_path, edit, fragments):
    bad = tmp_path / "bad.yaml"
    bad.write_text(edit(_shipped_text("chaparral")))
    out = tmp_path / "out"
    result = run_cli("synth", "dataset", out, "--biome", bad, "--images", "1", "--size", "32x24")
    assert_one_line_error(result, str(bad), *fragments)
    assert not out.exists()


def test_an_unknown_name_or_a_missing_file_is_one_line(tmp_path):
    out = tmp_path / "out"
    result = run_cli("synth", "dataset", out, "--biome", "tundra", "--images", "1")
    assert_one_line_error(result, "--biome", "tundra", "chaparral")
    missing = tmp_path / "nope.yaml"
    result = run_cli("synth", "log", out, "--biome", missing, "--size", "32x24")
    assert_one_line_error(result, str(missing), "no such file")
    assert not out.exists()


def test_the_example_of_docs_synth_md_is_a_valid_biome(tmp_path):
    text = (REPO / "docs" / "synth.md").read_text()
    section = text[text.index("## Biomes: `configs/biomes/<name>.yaml`") :]
    start = section.index("```yaml\n") + len("```yaml\n")
    block = section[start : section.index("\n```", start)]
    path: Path = tmp_path / "canyon.yaml"
    path.write_text(block)
    biome = load_biome(path)
    assert biome.name == "canyon" and biome.appearance["obstacle"].colour == (190, 90, 60)
    assert biome.trail_width == 3.0  # a key left out takes the schema's default


def test_a_biome_file_is_read_once_and_again_when_it_changes(tmp_path):
    path = tmp_path / "canyon.yaml"
    path.write_text(_shipped_text("chaparral").replace("name: chaparral", "name: canyon"))
    first = load_biome(path)
    assert load_biome(path) is first  # parsed once: a Biome is frozen, callers share it
    path.write_text(_shipped_text("chaparral").replace("name: chaparral", "name: canyon_b"))
    assert load_biome(path).name == "canyon_b"  # an edited file is read again
