"""`fewshot demo`: runs end to end and writes a report holding what it ran."""

from __future__ import annotations

from conftest import assert_one_line_error

from fewshot_seg.data.dataset import read_dataset


def test_demo_runs_and_reports(cli, tmp_path):
    out = tmp_path / "demo"
    result = cli("demo", "--out", out)
    assert result.code == 0, result.stderr
    report = (out / "report.md").read_text()
    assert "| Total | 32 |" in report
    assert len(read_dataset(out / "datasets" / "train")) == 24
    # Rerunning replaces the demo's own folder.
    assert cli("demo", "--out", out).code == 0


def test_demo_never_replaces_a_user_folder(cli, tmp_path):
    (tmp_path / "precious.txt").write_text("keep")
    assert_one_line_error(cli("demo", "--out", tmp_path), "not a demo folder")
    assert (tmp_path / "precious.txt").read_text() == "keep"
