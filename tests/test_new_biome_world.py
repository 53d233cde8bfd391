"""The same-day loop's world (`fewshot_seg.workflows.new_biome_world`).

Its pieces are rendered by a pool of processes or, with one worker (`--jobs 1`), in this
process in turn: the two give the same bytes, so a test or a one-process demo builds the
world the default demo builds.
"""

from __future__ import annotations

import pytest
from conftest import tree_digest

from fewshot_seg.synth.log import LogOptions
from fewshot_seg.workflows.new_biome_world import WorldSpec, build_world

# The least world: one small dataset and the two surveys (always built),
# at a low scan rate and few firings.
SPEC = WorldSpec(
    out_of_biome=("mojave",),
    new_biome="chaparral",
    images=2,
    size=(48, 32),
    seed=4,
    drive=LogOptions(rate_hz=0.5, azimuth_steps=32),
    drives=("survey", "test_drive"),
)


@pytest.mark.slow
def test_one_worker_builds_the_world_a_pool_builds(tmp_path):
    steps: list[str] = []
    here = build_world(SPEC, tmp_path / "here", step=steps.append, workers=1)
    pooled = build_world(SPEC, tmp_path / "pool", step=steps.append, workers=2)
    assert set(here) == set(pooled) == {"datasets/mojave", "survey", "test_drive",
                                         "survey_frames", "test"}  # fmt: skip
    digest = tree_digest(tmp_path / "here")
    other = tree_digest(tmp_path / "pool")
    # The frames' datasets name the log they came from: the only difference is that path.
    named = {
        name for name in digest if name.endswith("dataset.yaml") and digest[name] != other[name]
    }
    assert named == {"survey_frames/dataset.yaml", "test/dataset.yaml"}
    for name in named:
        text = (tmp_path / "pool" / name).read_text().replace(str(tmp_path / "pool"), "ROOT")
        assert text == (tmp_path / "here" / name).read_text().replace(
            str(tmp_path / "here"), "ROOT"
        )
    assert {n: d for n, d in digest.items() if n not in named} == {
        n: d for n, d in other.items() if n not in named
    }
    # Every piece is in it, with frames: not two equal empty folders.
    assert any(name.startswith("logs/survey/") for name in digest)
    assert sum(name.startswith("test/") and name.endswith(".png") for name in digest) > 2
    # A second build keeps every piece: nothing is rendered again.
    before = len(steps)
    build_world(SPEC, tmp_path / "here", step=steps.append, workers=1)
    assert not any("rendering" in step for step in steps[before:])
