"""formats/eval_report.py: metrics.json read back, and the run folder's checkpoint paths."""

from __future__ import annotations

import json

import pytest

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.eval_report import read_eval_metrics, write_eval_metrics
from fewshot_seg.formats.run_folder import RunFolder


def test_a_metrics_file_is_read_back_and_a_bad_one_is_an_error_naming_it(tmp_path):
    good = {"ontology": "offroad6", "classes": ["a"], "iou": {"a": 50.0}, "miou": 50.0}
    write_eval_metrics(tmp_path, good)
    # The file is the documented JSON, not an encoding of our own.
    assert json.loads((tmp_path / "metrics.json").read_text()) == good
    assert read_eval_metrics(tmp_path) == good
    cases = {
        "missing": (None, "no such file"),
        "not json": ("{miou: 3", "not a readable metrics file"),
        "a list": ("[1, 2]", "expected a JSON object"),
        "no miou": (json.dumps({k: v for k, v in good.items() if k != "miou"}), "no miou"),
    }
    for name, (text, fragment) in cases.items():
        folder = tmp_path / name.replace(" ", "_")
        folder.mkdir()
        if text is not None:
            (folder / "metrics.json").write_text(text)
        with pytest.raises(FewshotError, match=fragment) as raised:
            read_eval_metrics(folder)
        assert str(folder / "metrics.json") in str(raised.value)


def test_a_run_folder_names_its_checkpoints(tmp_path):
    run = RunFolder(tmp_path)
    assert run.checkpoint("best") == tmp_path / "checkpoints" / "best.safetensors"
    assert run.checkpoint("last") == run.last
    # A run without a validation set has no best: the fallback is its last.
    assert run.checkpoint("best", fallback=True) == run.last
    run.checkpoints.mkdir()
    run.best.write_bytes(b"")
    assert run.checkpoint("best", fallback=True) == run.best
    with pytest.raises(ValueError, match="state"):
        run.checkpoint("state")
