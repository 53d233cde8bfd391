"""Segmenter.

The original release's logits, our checkpoints, pretrained encoder files, bad checkpoints
(mmsegmentation's are in test_model_mmseg.py, unsafe files in test_model_pth.py).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
import yaml
from conftest import assert_one_line_error

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.model import SegmenterConfig, build_model, load_model, save_checkpoint
from fewshot_seg.model import weights as weights_module
from fewshot_seg.model.import_original import read_variant
from fewshot_seg.model.segmenter import resize_pos_embed
from fewshot_seg.model.weights import load_pretrained_encoder

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CASES = ["native_48x48", "resized_80x64", "padded_50x70"]


def tiny_config(**changes) -> SegmenterConfig:
    values = dict(
        encoder="vit_tiny_patch16_224",
        n_cls=5,
        image_size=(32, 32),
        encoder_kwargs={"embed_dim": 64, "depth": 2, "num_heads": 2, "patch_size": 8},
        drop_path_rate=0.0,
        decoder_dropout=0.0,
    )
    values.update(changes)
    return SegmenterConfig(**values)


def randomised(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Random values in every parameter (LayerNorms included), so a wrong mapping shows."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=generator) * 0.2 + (1.0 if p.ndim == 1 else 0))
    return model.eval()


@pytest.mark.parametrize("case", CASES)
def test_original_release_logits_match(segmenter_fixture, case):
    model = load_model(segmenter_fixture / "checkpoint.pth")
    x = torch.from_numpy(np.load(segmenter_fixture / f"input_{case}.npy"))
    reference = np.load(segmenter_fixture / f"logits_{case}.npy")
    with torch.no_grad():
        logits = model(x).numpy()
    assert logits.shape == reference.shape
    assert np.abs(logits - reference).max() <= 1e-4


def test_original_release_folder_and_variant(segmenter_fixture):
    # The variant carries !!python/tuple tags: yaml.safe_load refuses them, ours reads them.
    text = (segmenter_fixture / "variant.yml").read_text()
    with pytest.raises(yaml.YAMLError):
        yaml.safe_load(text)
    variant = read_variant(segmenter_fixture / "variant.yml")
    assert variant["net_kwargs"]["image_size"] == (48, 48)
    model = load_model(segmenter_fixture)  # the folder works as well as the file
    assert not model.training
    assert model.config.origin == "segmenter"
    assert model.n_cls == variant["net_kwargs"]["n_cls"]
    assert len(model.encoder.blocks) == variant["net_kwargs"]["n_layers"]
    assert len(model.decoder.blocks) == variant["net_kwargs"]["decoder"]["n_layers"]


def test_checkpoint_roundtrip_keeps_logits_and_ontology(tmp_path):
    ontology = load_ontology("offroad6")
    model = randomised(build_model(tiny_config(n_cls=ontology.num_classes)))
    path = save_checkpoint(model, tmp_path / "model.safetensors", ontology=ontology)
    assert (tmp_path / "model.yaml").is_file()
    again = save_checkpoint(model, tmp_path / "again.safetensors", ontology=ontology)
    assert path.read_bytes() == again.read_bytes()  # deterministic bytes (resume compares them)
    (tmp_path / "model.yaml").unlink()  # the metadata alone is enough
    loaded = load_model(path)
    assert loaded.ontology.classes == ontology.classes
    x = torch.randn(1, 3, 40, 24)
    with torch.no_grad():
        assert torch.equal(loaded(x), model(x))
        assert loaded(x).shape == (1, ontology.num_classes, 40, 24)


def test_output_shape_and_padding_crop():
    model = randomised(build_model(tiny_config()))
    x = torch.randn(1, 3, 21, 35)
    with torch.no_grad():
        logits = model(x)
        padded = torch.nn.functional.pad(x, (0, 5, 0, 3))
        # Our own zero padding is what the model sees: cropping its output gives the same.
        assert torch.allclose(model(padded)[:, :, :21, :35], logits, atol=1e-6)
    assert logits.shape == (1, 5, 21, 35)


def test_embedding_is_the_mean_patch_token_of_the_same_pass():
    model = randomised(build_model(tiny_config())).eval()
    x = torch.randn(2, 3, 21, 35)  # needs padding to the patch size
    with torch.no_grad():
        logits, embedding = model.forward_with_embedding(x)
        tokens, _ = model.encode(torch.nn.functional.pad(x, (0, 5, 0, 3)))
        assert torch.equal(logits, model(x))
        assert torch.allclose(embedding, tokens.mean(dim=1), atol=1e-6)
        assert torch.allclose(model.embed(x), embedding, atol=1e-6)
    assert embedding.shape == (2, tokens.shape[2])


def _vit_state(seed: int = 3) -> tuple[torch.nn.Module, dict[str, torch.Tensor]]:
    source = randomised(build_model(tiny_config()), seed)
    return source, {
        k[len("encoder.") :]: v for k, v in source.state_dict().items() if k.startswith("encoder.")
    }


def _jax_npz(encoder: torch.nn.Module, path) -> None:
    """Write a timm ViT as Google's JAX .npz layout (what timm's load_pretrained reads)."""
    sd = {k: v.detach().numpy() for k, v in encoder.state_dict().items()}
    heads = encoder.blocks[0].attn.num_heads
    dim = sd["cls_token"].shape[-1]
    w = {
        "embedding/kernel": sd["patch_embed.proj.weight"].transpose(2, 3, 1, 0),
        "embedding/bias": sd["patch_embed.proj.bias"],
        "cls": sd["cls_token"],
        "Transformer/posembed_input/pos_embedding": sd["pos_embed"],
        "Transformer/encoder_norm/scale": sd["norm.weight"],
        "Transformer/encoder_norm/bias": sd["norm.bias"],
    }
    for i in range(len(encoder.blocks)):
        b, p = f"blocks.{i}.", f"Transformer/encoderblock_{i}/"
        w[p + "LayerNorm_0/scale"], w[p + "LayerNorm_0/bias"] = (
            sd[b + "norm1.weight"],
            sd[b + "norm1.bias"],
        )
        w[p + "LayerNorm_2/scale"], w[p + "LayerNorm_2/bias"] = (
            sd[b + "norm2.weight"],
            sd[b + "norm2.bias"],
        )
        qkv_w = sd[b + "attn.qkv.weight"].reshape(3, dim, dim)
        qkv_b = sd[b + "attn.qkv.bias"].reshape(3, heads, dim // heads)
        for j, n in enumerate(("query", "key", "value")):
            w[p + f"MultiHeadDotProductAttention_1/{n}/kernel"] = qkv_w[j].T.reshape(dim, heads, -1)
            w[p + f"MultiHeadDotProductAttention_1/{n}/bias"] = qkv_b[j]
        proj = sd[b + "attn.proj.weight"].reshape(dim, heads, dim // heads).transpose(1, 2, 0)
        w[p + "MultiHeadDotProductAttention_1/out/kernel"] = proj
        w[p + "MultiHeadDotProductAttention_1/out/bias"] = sd[b + "attn.proj.bias"]
        for r in range(2):
            w[p + f"MlpBlock_3/Dense_{r}/kernel"] = sd[b + f"mlp.fc{r + 1}.weight"].T
            w[p + f"MlpBlock_3/Dense_{r}/bias"] = sd[b + f"mlp.fc{r + 1}.bias"]
    np.savez(path, **w)


@pytest.mark.parametrize("suffix", [".safetensors", ".pth", ".npz"])
def test_pretrained_encoder_from_local_file(tmp_path, suffix):
    from safetensors.torch import save_file

    source, state = _vit_state()
    path = tmp_path / f"vit{suffix}"
    if suffix == ".safetensors":
        save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    elif suffix == ".pth":
        torch.save({"model": {f"encoder.{k}": v for k, v in state.items()}}, path)
    else:
        _jax_npz(source.encoder, path)
    model = build_model(tiny_config())
    load_pretrained_encoder(model, str(path))
    for key, value in source.encoder.state_dict().items():
        assert torch.allclose(model.encoder.state_dict()[key], value, atol=1e-6), key


def test_pretrained_encoder_resizes_position_embeddings(tmp_path):
    from safetensors.torch import save_file

    _, state = _vit_state()
    path = tmp_path / "vit.safetensors"
    save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    model = build_model(tiny_config(image_size=(48, 64)))  # 6x8 grid instead of 4x4
    load_pretrained_encoder(model, str(path))
    assert model.encoder.pos_embed.shape == (1, 1 + 6 * 8, 64)
    assert torch.equal(model.encoder.blocks[0].attn.qkv.weight, state["blocks.0.attn.qkv.weight"])


def test_jax_npz_of_another_grid_is_resized_and_bad_ones_are_named(tmp_path):
    source, state = _vit_state()
    path = tmp_path / "vit.npz"
    _jax_npz(source.encoder, path)
    model = build_model(tiny_config(image_size=(48, 48)))  # 6x6 grid instead of 4x4
    load_pretrained_encoder(model, str(path))
    assert model.encoder.pos_embed.shape == (1, 1 + 6 * 6, 64)
    assert torch.equal(model.encoder.cls_token, state["cls_token"])

    jax = dict(np.load(path))
    del jax["Transformer/encoder_norm/scale"]
    np.savez(tmp_path / "lacks.npz", **jax)
    with pytest.raises(FewshotError, match="lacks.npz: not a timm JAX ViT .npz"):
        load_pretrained_encoder(build_model(tiny_config()), str(tmp_path / "lacks.npz"))
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(FewshotError, match="text.npz: not a timm JAX ViT .npz"):
        load_pretrained_encoder(build_model(tiny_config()), str(tmp_path / "text.npz"))
    beit = build_model(tiny_config(encoder="beit_base_patch16_224"))
    with pytest.raises(FewshotError, match="only a timm VisionTransformer encoder, not Beit"):
        load_pretrained_encoder(beit, str(path))


@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
@pytest.mark.parametrize("new_grid", [(6, 5), (3, 2), (4, 4)])
def test_position_embeddings_resize_by_the_peers_rule(mode, new_grid):
    """The peers resize with F.interpolate, align_corners=False and no antialiasing.

    The original release bilinear, mmseg bicubic; timm's default antialiasing differs both when the
    grid shrinks and, for bicubic, when it grows.
    """
    grid = torch.randn(1, 4 * 4, 8, generator=torch.Generator().manual_seed(0))
    resized = resize_pos_embed(grid, (4, 4), new_grid, mode=mode)
    image = grid.reshape(1, 4, 4, 8).permute(0, 3, 1, 2)
    peer = torch.nn.functional.interpolate(image, size=new_grid, mode=mode, align_corners=False)
    expected = peer.permute(0, 2, 3, 1).reshape(1, -1, 8)
    assert resized.shape == (1, new_grid[0] * new_grid[1], 8)
    assert torch.allclose(resized, expected, atol=1e-6)
    if new_grid == (4, 4):
        assert resized is grid


def test_pretrained_from_hugging_face_cache(tmp_path, monkeypatch):
    """A timm name resolves offline when the hub file is in the Hugging Face cache."""
    from safetensors.torch import save_file

    name = "vit_tiny_patch16_224.augreg_in21k_ft_in1k"
    repo = tmp_path / "models--timm--vit_tiny_patch16_224.augreg_in21k_ft_in1k"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text("abc123")
    (repo / "snapshots" / "abc123").mkdir(parents=True)
    _, state = _vit_state()
    save_file(
        {k: v.contiguous() for k, v in state.items()},
        str(repo / "snapshots/abc123/model.safetensors"),
    )
    monkeypatch.setattr(weights_module, "HUB_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(weights_module, "_network_reachable", lambda *a, **k: False)
    model = build_model(tiny_config(encoder=name))
    load_pretrained_encoder(model, True)
    assert torch.equal(model.encoder.cls_token, state["cls_token"])
    # The cache repository folder, or its snapshot, given as the pretrained path.
    for folder in (repo, repo / "snapshots" / "abc123"):
        model = build_model(tiny_config())
        load_pretrained_encoder(model, str(folder))
        assert torch.equal(model.encoder.cls_token, state["cls_token"])
    with pytest.raises(FewshotError, match="no weights in this folder"):
        load_pretrained_encoder(build_model(tiny_config()), str(tmp_path))


def test_pretrained_offline_without_file_says_where_to_put_it(tmp_path, monkeypatch):
    monkeypatch.setattr(weights_module, "HUB_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(weights_module, "_network_reachable", lambda *a, **k: False)
    model = build_model(tiny_config(encoder="vit_tiny_patch16_224.augreg_in21k_ft_in1k"))
    with pytest.raises(FewshotError) as error:
        load_pretrained_encoder(model, True)
    assert "pretrained: " in error.value.message and "weights/" in error.value.message
    with pytest.raises(FewshotError, match="no such pretrained weights file"):
        load_pretrained_encoder(model, str(tmp_path / "missing.npz"))


def test_pretrained_file_of_another_shape_is_an_error(tmp_path):
    from safetensors.torch import save_file

    other = build_model(
        tiny_config(encoder_kwargs={"embed_dim": 32, "depth": 1, "num_heads": 1, "patch_size": 8})
    )
    state = {
        k[len("encoder.") :]: v.contiguous()
        for k, v in other.state_dict().items()
        if k.startswith("encoder.")
    }
    path = tmp_path / "small.safetensors"
    save_file(state, str(path))
    with pytest.raises(FewshotError, match="small.safetensors"):
        load_pretrained_encoder(build_model(tiny_config()), str(path))


class NotATensor:
    """A pickled object that only a full unpickle would rebuild."""


def test_bad_checkpoints_are_one_line_errors(tmp_path, cli):
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"\x01\x02not a checkpoint\x00")
    with pytest.raises(FewshotError, match="unknown binary format"):
        load_model(garbage)

    unsafe = tmp_path / "unsafe.pth"
    torch.save({"model": NotATensor()}, unsafe)  # a full unpickle would run arbitrary code
    calls = re.escape(f"{NotATensor.__module__}.NotATensor")  # tests.test_model under pytest
    with pytest.raises(FewshotError, match=f"refused: its pickle calls {calls}"):
        load_model(unsafe)
    plain = tmp_path / "plain.pth"
    torch.save({"weight": torch.zeros(2)}, plain)
    with pytest.raises(FewshotError, match=r"unknown checkpoint layout: 1 tensors \(weight\)"):
        load_model(plain)
    with pytest.raises(FewshotError, match="no such checkpoint"):
        load_model(tmp_path / "missing.safetensors")
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"\x00" * 16)
    with pytest.raises(FewshotError, match="broken.safetensors"):
        load_model(broken)
    # Through the CLI, a bad pretrained path in a training config is one error line too.
    result = cli("train", "tiny", "--data", tmp_path / "nothing", "--out", tmp_path / "run")
    assert_one_line_error(result, "nothing")
