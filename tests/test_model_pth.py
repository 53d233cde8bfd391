""".pth files: a pickle that would run code is refused before anything runs.

A file that is not a checkpoint is named for what it is.
"""

from __future__ import annotations

import os
import pickle
import struct
import zipfile

import pytest
import torch
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.model import load_model


class Payload:
    """What a malicious checkpoint pickles: unpickling it calls os.system."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _malicious(tmp_path, kind: str):
    marker = tmp_path / f"ran_{kind}"
    path = tmp_path / f"{kind}.pth"
    data = {"state_dict": {"w": torch.zeros(2)}, "meta": {"hook": Payload(marker)}}
    if kind == "zip":
        torch.save(data, path)
    elif kind == "legacy":
        torch.save(data, path, _use_new_zipfile_serialization=False)
    else:
        path.write_bytes(pickle.dumps(data))
    return path, marker


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")  # the raw pickle's
@pytest.mark.parametrize("kind", ["zip", "legacy", "raw_pickle"])
def test_code_in_a_pickle_is_refused_and_never_runs(tmp_path, kind):
    path, marker = _malicious(tmp_path, kind)
    with pytest.raises(FewshotError) as error:
        load_model(path)
    assert "system" in error.value.message and "nothing was run" in error.value.message
    assert not marker.exists()
    # Through the CLI: exit 2, one line, nothing written, still nothing run.
    result = run_cli("export", path, "--onnx", tmp_path / "m.onnx")
    assert_one_line_error(result, path.name, "refused", "system")
    assert not marker.exists() and not (tmp_path / "m.onnx").exists()


def test_the_payload_would_run_under_a_full_unpickle(tmp_path):
    """The control.

    The same file, fully unpickled, does create the marker (so the test above would see it had
    anything run).
    """
    path, marker = _malicious(tmp_path, "zip")
    torch.load(path, weights_only=False)  # the unsafe load this project never does
    assert marker.exists()


def test_a_whole_pickled_model_says_to_save_its_state_dict(tmp_path):
    path = tmp_path / "whole.pth"
    torch.save(torch.nn.Conv2d(3, 4, 1), path)
    result = run_cli("export", path, "--onnx", tmp_path / "m.onnx")
    assert_one_line_error(result, "whole.pth", "torch.nn.modules.conv.Conv2d", "state_dict()")


def _safetensors_bytes() -> bytes:
    header = b'{"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}'
    return struct.pack("<Q", len(header)) + header + b"\x00" * 4


def _zip_of(path, names) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        for name in names:
            archive.writestr(name, b"x")


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"model: vit_small\nweights: none\n", "a text file (starts 'model: vit_small')"),
        (b"version https://git-lfs.github.com/spec/v1\noid sha256:ab\n", "Git LFS pointer"),
        (b"<!DOCTYPE html><html><body>404</body></html>", "an HTML page"),
        (b"", "an empty file"),
        (b"\x00" * 257 + b"ustar" + b"\x00" * 250, "a tar archive"),
        (b"\x1f\x8b\x08\x00" + b"\x00" * 8, "a gzip file"),
        (b"\x89HDF\r\n\x1a\n" + b"\x00" * 8, "an HDF5 file"),
        (b"\x93NUMPY\x01\x00" + b"\x00" * 8, "a NumPy .npy array"),
        (_safetensors_bytes(), "a safetensors file: name it .safetensors"),
        ("zip", "a zip archive that is not a torch checkpoint (holds notes.txt, a.csv)"),
        ("npz", "a NumPy .npz archive"),
    ],
)
def test_a_file_that_is_no_checkpoint_says_what_it_is(tmp_path, content, fragment):
    path = tmp_path / "model.pth"
    if content == "zip":
        _zip_of(path, ["notes.txt", "a.csv"])
    elif content == "npz":
        _zip_of(path, ["embedding.npy", "cls.npy"])
    else:
        path.write_bytes(content)
    before = path.read_bytes()
    result = run_cli("export", path, "--onnx", tmp_path / "m.onnx")
    assert_one_line_error(result, "model.pth", fragment, "supported: this project's")
    assert path.read_bytes() == before  # inputs are never modified


def test_truncated_torch_archive_is_named(tmp_path):
    path = tmp_path / "cut.pth"
    torch.save({"state_dict": {"w": torch.zeros(1000)}}, path)
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(FewshotError, match="cut.pth") as error:
        load_model(path)
    assert "zip" in error.value.message or "torch archive" in error.value.message
