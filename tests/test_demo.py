"""`fewshot demo`: the whole pipeline, small, end to end; and its report."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest
from conftest import assert_one_line_error


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    from conftest import run_cli

    out = tmp_path_factory.mktemp("demo") / "demo"
    result = run_cli(
        "demo", "--out", out, "--images", "30", "--epochs", "8", "--shots", "10", "--size", "128x96"
    )
    assert result.code == 0, result.stderr
    return out


def test_demo_report_holds_every_table_and_picture(small_demo):
    report = (small_demo / "report.md").read_text()
    headings = ("## Datasets", "## Segmentation", "## Semantic voxel map", "## What to label")
    for heading in (*headings, "## Time"):
        assert heading in report
    assert "| range |" in report and "| bayes |" in report
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (small_demo / link).is_file(), link
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert any("confusion.png" in p for p in pictures)
    assert any("bev.png" in p for p in pictures)
    assert any("samples/" in p for p in pictures)
    assert any("miou_vs_shots.png" in p for p in pictures)
    assert any(p.endswith("select/preview.png") for p in pictures)


def test_demo_selects_frames_to_label_before_the_reverse(small_demo):
    import yaml

    picks = pd.read_csv(small_demo / "select" / "selection.csv")
    assert 1 <= len(picks) <= 6 and (small_demo / "select" / "annotations.xml").is_file()
    meta = yaml.safe_load((small_demo / "select" / "select.yaml").read_text())
    assert len(meta["reverses_ns"]) == 1  # the popup drive backs out once
    reverse = meta["reverses_ns"][0]
    before = picks["stamp_ns"].between(reverse - 3_000_000_000, reverse)
    assert (picks.loc[before, "reason"] == "reverse").any()


def test_few_shot_improves_the_new_biome(small_demo):
    """The paper's few-shot gain, small: 10 in-biome samples raise the new biome's mIoU,
    and the trained model beats predicting nothing (every IoU 0)."""
    results = pd.read_csv(small_demo / "experiment" / "results.csv")
    zero = results[results["in_biome"] == 0]["miou"].item()
    few = results[results["in_biome"] == 10]["miou"].item()
    assert few > zero
    assert few > 10.0
    metrics = json.loads((small_demo / "maps" / "eval" / "map_metrics.json").read_text())
    assert set(metrics["methods"]) == {"range", "bayes"}


def test_demo_never_replaces_a_user_folder(cli, tmp_path):
    (tmp_path / "precious.txt").write_text("keep")
    assert_one_line_error(cli("demo", "--out", tmp_path), "not a demo folder")
    assert (tmp_path / "precious.txt").read_text() == "keep"
