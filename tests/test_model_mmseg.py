"""mmsegmentation Segmenter checkpoints written by mmseg's own code give mmseg's logits.

The fixture (tests/fixtures/mmseg_segmenter/, made by its make_fixture.py in a venv with
mmsegmentation 1.2.2) holds a plain checkpoint with a patch-embedding bias, one as mmseg 1.2
builds it (no bias), the Runner's own iter_1.pth, and mmseg's encode_decode / slide logits.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.evaluate.inference import InferenceOptions, Predictor
from fewshot_seg.formats.images import read_label
from fewshot_seg.model import Segmenter, load_model, save_checkpoint
from fewshot_seg.model.import_mmseg import read_config_text
from fewshot_seg.model.pth import Placeholder, read_pth
from tests.support.ties import assert_argmax_equal, top_two_margin

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FIXTURE = Path(__file__).parent / "fixtures" / "mmseg_segmenter"
CHECKPOINTS = ["plain_patch_bias", "plain_mmseg122", "iter_1"]
INPUTS = ["native_64x64", "nonsquare_96x64", "unaligned_70x50", "samecount_32x128"]
CLASSES = ("grass", "tree", "rock", "sky", "trail")


@cache
def fixture_inputs() -> dict[str, np.ndarray]:
    return dict(np.load(FIXTURE / "inputs.npz"))


@cache
def reference(name: str) -> dict[str, np.ndarray]:
    return dict(np.load(FIXTURE / f"logits_{name}.npz"))


@cache
def loaded(name: str) -> Segmenter:
    return load_model(FIXTURE / f"{name}.pth")


def assert_matches(logits: np.ndarray, expected: np.ndarray, tolerance: float = 1e-4) -> None:
    """Logits within ``tolerance`` of mmseg's, and the same class wherever that decides it.

    A pixel whose two best classes are closer than twice the tolerance is decided by rounding
    (which differs between CPUs and BLAS kernels): it is not compared.
    """
    assert logits.shape == expected.shape
    assert np.abs(logits - expected).max() <= tolerance
    assert_argmax_equal(logits, expected, axis=1, tol=tolerance)


def rgb_batch() -> torch.Tensor:
    """The fixture's BGR uint8 image as the (1, 3, H, W) RGB uint8 the Predictor takes."""
    bgr = fixture_inputs()["image_bgr"]
    return torch.from_numpy(np.ascontiguousarray(bgr[..., ::-1].transpose(2, 0, 1)))[None]


@pytest.mark.parametrize("case", INPUTS)
@pytest.mark.parametrize("name", CHECKPOINTS)
def test_mmseg_logits_match(name, case):
    with torch.no_grad():
        logits = loaded(name)(torch.from_numpy(fixture_inputs()[case])).numpy()
    assert_matches(logits, reference(name)[case])


@pytest.mark.parametrize("name", CHECKPOINTS)
def test_mmseg_slide_inference_matches(name):
    """The Predictor reads mmseg's preprocessing and slide settings from the checkpoint.

    The data preprocessor (BGR -> RGB, ImageNet mean / std) and slide inference with its
    test_cfg crop 40 / stride 24.
    """
    for batch in (1, 4):
        predictor = Predictor(loaded(name), InferenceOptions(mode="slide", batch=batch))
        assert (predictor.window, predictor.stride) == ((40, 40), (24, 24))
        logits = predictor.logits(rgb_batch()).numpy()
        assert_matches(logits, reference(name)["slide"])


def test_assert_matches_catches_a_changed_class_and_skips_only_near_ties():
    """Negative control of assert_matches on mmseg's slide logits.

    One logit raised beyond the tolerance, so that a decisive pixel (two best classes more
    than twice the tolerance apart) changes class, fails; the same at the image's nearest tie
    (2e-6 apart), within the tolerance, is rounding and passes.
    """
    expected = reference("plain_mmseg122")["slide"]
    tolerance = 1e-4
    margin = top_two_margin(expected, axis=1)

    def raised_second(pixel: tuple[int, int, int], by: float) -> np.ndarray:
        n, y, x = pixel
        second = np.argsort(expected[n, :, y, x])[-2]
        changed = expected.copy()
        changed[n, second, y, x] += by
        assert changed[n, :, y, x].argmax() == second  # the pixel's class did change
        return changed

    # The decisive pixel nearest to a tie: the smallest change of class that must be caught.
    closest = np.where(margin > 2 * tolerance, margin, np.inf)
    pixel = np.unravel_index(np.argmin(closest), margin.shape)
    changed = raised_second(pixel, float(margin[pixel]) + 1e-6)
    with pytest.raises(AssertionError, match=r"argmax differs at 1 of \d+ decisive positions"):
        assert_argmax_equal(changed, expected, axis=1, tol=tolerance)
    with pytest.raises(AssertionError):
        assert_matches(changed, expected, tolerance)

    tie = np.unravel_index(np.argmin(margin), margin.shape)
    assert margin[tie] < tolerance / 10
    assert_matches(raised_second(tie, float(margin[tie]) + tolerance / 10), expected, tolerance)


def test_slide_options_override_the_checkpoint():
    model = loaded("plain_mmseg122")
    predictor = Predictor(model, InferenceOptions(mode="slide", window=32))
    assert (predictor.window, predictor.stride) == ((32, 32), (32, 32))
    predictor = Predictor(model, InferenceOptions(mode="slide", stride=16))
    assert (predictor.window, predictor.stride) == ((40, 40), (16, 16))
    with pytest.raises(FewshotError, match="--stride"):
        Predictor(model, InferenceOptions(mode="slide", stride=48))  # past its 40 px crop


def test_config_text_gives_what_the_shapes_do_not():
    model = loaded("plain_mmseg122")
    config = model.config
    assert config.origin == "mmseg"
    assert config.encoder_kwargs["num_heads"] == 3  # width / 64 would say 1
    assert model.encoder.blocks[0].attn.num_heads == 3
    assert config.decoder_heads == 6
    assert model.decoder.blocks[0].attn.num_heads == 6
    assert config.decoder_mlp_ratio == 2.0
    assert config.image_size == (64, 64)
    assert config.encoder_norm_eps == 1e-6 and config.decoder_norm_eps == 1e-5
    assert config.pos_embed_interpolation == "bicubic"
    np.testing.assert_allclose(config.mean, (0.485, 0.456, 0.406), atol=1e-6)
    np.testing.assert_allclose(config.std, (0.229, 0.224, 0.225), atol=1e-6)
    assert (config.slide_window, config.slide_stride) == ((40, 40), (24, 24))
    assert tuple(model.ontology.classes) == CLASSES
    # mmseg 1.2 trains without a patch-embedding bias: a zero bias is the same network.
    assert torch.count_nonzero(model.encoder.patch_embed.proj.bias) == 0
    assert torch.count_nonzero(loaded("plain_patch_bias").encoder.patch_embed.proj.bias) > 0


def test_mmseg_rules_are_what_the_fixture_checks():
    """The same weights with the original release's rules miss mmseg's logits.

    The release pads, upsamples to the padded size and crops, and always resizes the position
    embeddings: the fixture would catch a wrong rule.
    """
    model = loaded("plain_mmseg122")
    other = Segmenter(dataclasses.replace(model.config, origin="fewshot-seg")).eval()
    other.load_state_dict(model.state_dict())
    x = fixture_inputs()
    with torch.no_grad():
        for case in ("unaligned_70x50", "samecount_32x128"):
            diff = np.abs(
                other(torch.from_numpy(x[case])).numpy() - reference("plain_mmseg122")[case]
            )
            assert diff.max() > 1e-2, case
        native = other(torch.from_numpy(x["native_64x64"])).numpy()
    assert_matches(native, reference("plain_mmseg122")["native_64x64"])


def test_saved_import_keeps_its_origin(tmp_path):
    """An imported model saved as this project's checkpoint keeps mmseg's rules and settings."""
    path = save_checkpoint(loaded("iter_1"), tmp_path / "mine.safetensors")
    again = load_model(path)
    assert again.config.origin == "mmseg" and again.config.slide_window == (40, 40)
    with torch.no_grad():
        logits = again(torch.from_numpy(fixture_inputs()["unaligned_70x50"])).numpy()
    assert_matches(logits, reference("iter_1")["unaligned_70x50"])


def test_runner_checkpoint_objects_are_inert_placeholders():
    """The Runner's message_hub holds mmengine HistoryBuffers and numpy arrays.

    Read as inert placeholders (none of mmengine's code runs, nor need it be installed), the
    weights and config text intact.
    """
    data = read_pth(FIXTURE / "iter_1.pth", "test")
    buffer = data["message_hub"]["log_scalars"]["train/loss"]
    assert isinstance(buffer, Placeholder)
    assert buffer.pickled_name == "mmengine.logging.history_buffer.HistoryBuffer"
    assert isinstance(data["meta"]["cfg"], str) and data["meta"]["iter"] == 1
    assert all(isinstance(v, torch.Tensor) for v in data["state_dict"].values())


def test_bgr_trained_network_takes_rgb(tmp_path):
    """A network trained without bgr_to_rgb sees BGR.

    The import reverses the patch embedding's input channels and mean / std, so RGB in gives
    mmseg's BGR logits.
    """
    data = read_pth(FIXTURE / "plain_mmseg122.pth", "test")
    data["meta"]["cfg"] = data["meta"]["cfg"].replace("bgr_to_rgb=True", "bgr_to_rgb=False")
    assert "bgr_to_rgb=False" in data["meta"]["cfg"]
    path = tmp_path / "bgr.pth"
    torch.save({"meta": data["meta"], "state_dict": data["state_dict"]}, path)
    model = load_model(path)
    np.testing.assert_allclose(model.config.mean, (0.406, 0.456, 0.485), atol=1e-6)
    x = torch.from_numpy(fixture_inputs()["nonsquare_96x64"])  # in the network's BGR order
    with torch.no_grad():
        logits = model(x.flip(1)).numpy()
    assert_matches(logits, reference("plain_mmseg122")["nonsquare_96x64"])


def test_predict_slide_through_the_cli(tmp_path):
    """`fewshot predict --mode slide` on an mmseg checkpoint: mmseg's slide probabilities."""
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), fixture_inputs()["image_bgr"])
    out = tmp_path / "out"
    result = run_cli(
        "predict", FIXTURE / "plain_mmseg122.pth", image, "--out", out, "--save-probs",
        "--mode", "slide", "--device", "cpu", "--threshold", "0",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    probs = np.load(out / "frame.npy").astype(np.float32)
    expected = torch.softmax(torch.from_numpy(reference("plain_mmseg122")["slide"][0]), 0)
    tolerance = 1e-3
    assert np.abs(probs - expected.numpy()).max() <= tolerance  # float16 probabilities
    labels = read_label(out / "frame.png")  # a palette PNG: its indices are the classes
    # The labels are the argmax of the float32 probabilities the float16 ones were rounded
    # from (by at most half a float16 step below 1, 2**-12): those agree within tolerance +
    # 2**-12. This tiny 5-class network is unsure (best probability 0.67 at most): 2.2 % of
    # the image's pixels (118 of 5400) have their two best classes within twice that, above
    # the default 1 % share of near-ties allowed.
    assert_argmax_equal(
        labels, expected.numpy(), axis=0, tol=tolerance + 2**-12, max_tie_share=0.03
    )


def test_onnx_export_follows_the_mmseg_rule(tmp_path):
    pytest.importorskip("onnx")
    onnxruntime = pytest.importorskip("onnxruntime")
    path = tmp_path / "m.onnx"
    result = run_cli("export", FIXTURE / "plain_mmseg122.pth", "--onnx", path)
    assert result.code == 0, result.stderr
    assert "note: mmseg checkpoint" in result.stderr
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["origin"] == "mmseg"
    for case in ("unaligned_70x50", "nonsquare_96x64", "native_64x64"):
        (logits,) = session.run(None, {"image": fixture_inputs()[case]})
        assert_matches(logits, reference("plain_mmseg122")[case])


def _edited(tmp_path: Path, name: str, edit) -> Path:
    data = read_pth(FIXTURE / "plain_mmseg122.pth", "test")
    state, meta = dict(data["state_dict"]), dict(data["meta"])
    edit(state, meta)
    path = tmp_path / name
    torch.save({"meta": meta, "state_dict": state}, path)
    return path


def test_what_the_importer_cannot_reproduce_is_named(tmp_path):
    def extra_key(state, meta):
        state["backbone.pre_ln.weight"] = torch.ones(96)

    def patch_norm(state, meta):
        meta["cfg"] = meta["cfg"].replace("patch_size=16,", "patch_size=16, patch_norm=True,")

    def broken_text(state, meta):
        meta["cfg"] = "model = dict(\n"

    def fcn_head(state, meta):
        del state["decode_head.cls_emb"]

    cases = [
        (extra_key, "backbone.pre_ln.weight"),
        (patch_norm, "patch_norm=True is not supported"),
        (broken_text, "config text is not readable Python"),
        (fcn_head, "not Segmenter's mask head"),
    ]
    for edit, fragment in cases:
        path = _edited(tmp_path, f"{edit.__name__}.pth", edit)
        with pytest.raises(FewshotError, match=fragment):
            load_model(path)
    result = run_cli("export", tmp_path / "extra_key.pth", "--onnx", tmp_path / "x.onnx")
    assert_one_line_error(result, "extra_key.pth", "backbone.pre_ln.weight")
    assert not (tmp_path / "x.onnx").exists()


def test_config_text_is_parsed_not_run(tmp_path):
    marker = tmp_path / "ran"
    text = (
        f"import os\nos.system('touch {marker}')\nflag = os.path.exists('x')\n"
        "model = dict(backbone=dict(num_heads=3, img_size=(64, 64)), x=[1, -2.5, (3,)])\n"
    )
    values = read_config_text(text)
    assert values == {
        "model": {"backbone": {"num_heads": 3, "img_size": (64, 64)}, "x": [1, -2.5, (3,)]}
    }
    assert not marker.exists()


def test_config_text_leaves_out_a_dict_unpacking():
    """``{**base}`` is not a literal: its assignment is left out (it was a TypeError)."""
    text = "base = dict(num_heads=3)\nmodel = {**base, 'x': 1}\nhead = {'k': 2}\n"
    assert read_config_text(text) == {"base": {"num_heads": 3}, "head": {"k": 2}}
