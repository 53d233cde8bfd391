"""A fleet's logs: `fewshot map` of many logs through the experiment's launcher.

One map folder per log (each as the single-log command writes it), statuses, resuming, a
failing log that stops no other, bad input, and submitit's local cluster (real subprocesses).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import run_cli

from tests.support.world import write_synthetic_log


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fleet") / "logs"
    for k, name in enumerate(("drive_a", "drive_b", "drive_c")):
        write_synthetic_log(root / name, scans=3, images=False, seed=k, yaw_rate=0.1 * k)
    return root


def test_a_fleet_maps_every_log_as_one_log_would(logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "maps"
    result = run_cli("map", str(logs / "drive_*"), "--out", out)
    assert result.code == 0, result.stderr
    assert result.stdout.strip() == f"wrote {out} (3 logs)"
    single = tmp_path / "single"
    assert run_cli("map", logs / "drive_b", "--out", single).code == 0
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "drive_b" / "voxels.parquet"),
        pd.read_parquet(single / "voxels.parquet"),
    )
    meta = yaml.safe_load((out / "fleet.yaml").read_text())
    assert meta["command"] == "map" and sorted(meta["logs"]) == ["drive_a", "drive_b", "drive_c"]
    status = run_cli("map", "--status", out)
    assert status.code == 0
    assert status.stdout.splitlines() == ["drive_a: done", "drive_b: done", "drive_c: done"]

    # Resumable: a complete map is kept, a missing one is made again.
    shutil.rmtree(out / "drive_c")
    before = (out / "drive_a" / "map.yaml").stat().st_mtime_ns
    again = run_cli("map", logs / "drive_a", logs / "drive_b", logs / "drive_c", "--out", out)
    assert again.code == 0, again.stderr
    assert "drive_a: done before, kept" in again.stderr and "1 of 3 logs to run" in again.stderr
    assert (out / "drive_a" / "map.yaml").stat().st_mtime_ns == before
    assert (out / "drive_c" / "map.yaml").is_file()


def test_a_failing_log_is_failed_and_the_others_done(logs: Path, tmp_path: Path) -> None:
    broken = tmp_path / "logs" / "drive_x"
    shutil.copytree(logs / "drive_a", broken)
    (broken / "poses.csv").write_text("stamp_ns,x\n")
    out = tmp_path / "maps"
    result = run_cli("map", logs / "drive_a", broken, "--out", out)
    assert result.code == 1
    assert f"error: {out / 'drive_x'}: error: " in result.stderr
    assert (out / "drive_a" / "map.yaml").is_file() and not (out / "drive_x").exists()
    lines = run_cli("map", "--status", out).stdout.splitlines()
    assert lines[0] == "drive_a: done" and lines[1].startswith("drive_x: failed: error: ")


def test_fleet_bad_input_exits_2(logs: Path, tmp_path: Path) -> None:
    for args, what in (
        ((str(logs / "nope_*"), "--out", tmp_path / "m"), "matches no log folder"),
        ((logs / "drive_a", logs / "drive_b", "--out", tmp_path / "m", "--rerun", "x.rrd"), ""),
        (("--status", tmp_path), "not a fleet folder"),
        ((logs / "drive_a", logs / "drive_b", "--out", tmp_path / "m", "--launcher", "x"), ""),
    ):
        result = run_cli("map", *args)
        assert result.code == 2, result.stderr
        assert result.stderr.startswith("error: ") and what in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists()


@pytest.mark.slow
def test_a_fleet_on_submitits_local_cluster(logs: Path, tmp_path: Path) -> None:
    """One submitit job per log (subprocesses of submitit's local cluster)."""
    pytest.importorskip("submitit")
    out = tmp_path / "maps"
    result = run_cli(
        "map", logs / "drive_a", logs / "drive_b", "--out", out, "--launcher", "submitit",
        "--submitit-cluster", "local", "--time-min", "10",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert (out / "drive_a" / "map.yaml").is_file() and (out / "drive_b" / "map.yaml").is_file()
    assert any((out / "submitit").iterdir())
    for name in ("drive_a", "drive_b"):
        assert (out / "status" / f"{name}.job").is_file()
    assert run_cli("map", "--status", out).stdout.splitlines() == [
        "drive_a: done",
        "drive_b: done",
    ]
