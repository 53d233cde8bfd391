"""`fewshot export --onnx`: dynamic batch / height / width, logits equal to torch."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import assert_one_line_error, run_cli

from tests.support.evaluate import make_checkpoint


@pytest.mark.slow
def test_onnx_export_has_dynamic_sizes_and_matches_torch(tmp_path):
    pytest.importorskip("onnx")
    onnxruntime = pytest.importorskip("onnxruntime")
    import onnx

    from fewshot_seg.model import load_model

    checkpoint = make_checkpoint(tmp_path / "m.safetensors", seed=3)
    path = tmp_path / "m.onnx"
    result = run_cli("export", checkpoint, "--onnx", path)
    assert result.code == 0, result.stderr
    assert "onnxruntime matches torch" in result.stdout
    graph = onnx.load(str(path))
    metadata = {p.key: p.value for p in graph.metadata_props}
    assert json.loads(metadata["classes"])[0] == "ground"
    dims = graph.graph.input[0].type.tensor_type.shape.dim
    assert [d.dim_param for d in dims] == ["batch", "", "height", "width"]
    # Sizes other than the ones the export checked itself: odd, tall, native-grid multiples.
    model = load_model(checkpoint)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    generator = torch.Generator().manual_seed(1)
    for shape in [(3, 3, 21, 13), (1, 3, 64, 8), (1, 3, 31, 97), (2, 3, 48, 48)]:
        x = torch.randn(shape, generator=generator)
        with torch.no_grad():
            expected = model(x).numpy()
        (logits,) = session.run(None, {"image": x.numpy()})
        assert logits.shape == expected.shape
        assert np.abs(logits - expected).max() <= 1e-4, shape


def test_bad_export_arguments(tmp_path):
    checkpoint = make_checkpoint(tmp_path / "m.safetensors")
    assert_one_line_error(
        run_cli("export", checkpoint, "--onnx", tmp_path / "m.txt"), "m.txt", ".onnx"
    )
    assert_one_line_error(
        run_cli("export", tmp_path / "none.safetensors", "--onnx", tmp_path / "m.onnx"),
        "none.safetensors",
    )
    assert not (tmp_path / "m.onnx").exists()
