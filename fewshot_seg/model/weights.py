"""Weights for Segmenter: pretrained encoders and the key maps of other releases.

- Pretrained encoders come from timm (the model hub, where a network exists) or a local file:
  timm's JAX ``.npz`` (read by timm's own loader), ``.safetensors`` or a ``.pth`` state dict.
- The original Segmenter release (rstrudel/segmenter) stores ``{"model": state_dict}`` in
  ``checkpoint.pth`` with ``variant.yml`` beside it; its encoder uses timm's parameter names
  and its decoder those of :class:`~fewshot_seg.model.segmenter.MaskTransformer`.
- mmsegmentation's Segmenter stores ``backbone.*`` (its own ViT: ``layers.N.ln1``,
  ``attn.attn.in_proj_weight``, ``ffn.layers.0.0``, ...) and ``decode_head.*``
  (``dec_proj``, ``patch_proj`` as an ``nn.Linear``, ...); :func:`convert_mmseg_state_dict`
  maps them onto this project's names.

Every ``.pth`` is read with ``torch.load(weights_only=True)``: tensors and plain containers
only, never an arbitrary unpickle.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch
import yaml

from fewshot_seg.errors import FewshotError
from fewshot_seg.model.segmenter import IMAGENET_MEAN_STD, VIT_MEAN_STD, Segmenter, SegmenterConfig

WEIGHT_SUFFIXES = (".npz", ".safetensors", ".pth", ".pt", ".bin")


# ----------------------------------------------------------------------------- reading files


def read_state_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``.safetensors`` or ``.pth`` file (tensors only) into a dict."""
    path = Path(path)
    if not path.is_file():
        raise FewshotError(path, "no such file")
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            return dict(load_file(str(path)))
        except (SafetensorError, OSError, ValueError) as exc:
            raise FewshotError(path, f"not a readable safetensors file: {exc}") from None
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle / zip errors of all kinds: the file is the problem
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FewshotError(
            path, f"not a tensors-only checkpoint (read with weights_only=True): {first}"
        ) from None
    if not isinstance(data, dict):
        raise FewshotError(path, "expected a dict of tensors")
    return data


def unwrap_state_dict(data: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The state dict inside the usual wrappers (``model``, ``state_dict``, ``module``)."""
    for key in ("model", "state_dict", "module"):
        inner = data.get(key)
        if isinstance(inner, dict) and any(isinstance(v, torch.Tensor) for v in inner.values()):
            data = inner
            break
    state = {k: v for k, v in data.items() if isinstance(v, torch.Tensor)}
    return {k.removeprefix("module."): v for k, v in state.items()}


class _TupleSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus the one Python tag ``yaml.dump`` writes into ``variant.yml``."""


_TupleSafeLoader.add_constructor(
    "tag:yaml.org,2002:python/tuple",
    lambda loader, node: tuple(loader.construct_sequence(node, deep=True)),
)


def read_variant(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read an original Segmenter ``variant.yml`` (safe loader; ``!!python/tuple`` allowed)."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_TupleSafeLoader)  # noqa: S506
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise FewshotError(path, f"not a readable variant.yml: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("net_kwargs"), dict):
        raise FewshotError(path, "variant.yml has no 'net_kwargs' mapping")
    return data


# ----------------------------------------------------------------------- original release


def config_from_variant(variant: dict[str, Any], where: str = "variant.yml") -> SegmenterConfig:
    """The :class:`SegmenterConfig` of an original release's ``net_kwargs``.

    The original builds its own ViT from ``d_model``, ``n_layers``, ``n_heads``, ``patch_size``
    (MLP 4x); the same shapes are a timm ViT with those overrides. A backbone timm knows keeps
    its name (``vit_small_patch16_384``); ``vit_custom`` and the like become timm's generic
    ``vit_base_patch16_224`` reshaped by the overrides.
    """
    import timm

    net = variant["net_kwargs"]
    try:
        decoder = dict(net.get("decoder") or {})
        if decoder.get("name", "mask_transformer") != "mask_transformer":
            raise FewshotError(
                where, f"decoder {decoder.get('name')!r} is not the mask transformer"
            )
        backbone = str(net.get("backbone", "vit_custom"))
        distilled = bool(net.get("distilled", False))
        if distilled and "distilled" not in backbone:
            raise FewshotError(where, f"distilled backbone {backbone!r} unknown to timm")
        name = backbone if timm.is_model(backbone) else "vit_base_patch16_224"
        d_model = int(net["d_model"])
        size = net.get("image_size", (224, 224))
        size = (int(size), int(size)) if isinstance(size, int) else tuple(int(s) for s in size)
        mean, std = IMAGENET_MEAN_STD if net.get("normalization") == "deit" else VIT_MEAN_STD
        return SegmenterConfig(
            encoder=name,
            n_cls=int(net["n_cls"]),
            image_size=size,
            encoder_kwargs={
                "embed_dim": d_model,
                "depth": int(net["n_layers"]),
                "num_heads": int(net["n_heads"]),
                "patch_size": int(net["patch_size"]),
                "mlp_ratio": 4.0,
            },
            dropout=float(net.get("dropout", 0.0)),
            drop_path_rate=float(net.get("drop_path_rate", 0.0)),
            decoder_layers=int(decoder.get("n_layers", 2)),
            decoder_heads=max(1, d_model // 64),
            decoder_dropout=float(decoder.get("dropout", 0.1)),
            decoder_drop_path_rate=float(decoder.get("drop_path_rate", 0.0)),
            mean=mean,
            std=std,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FewshotError(where, f"bad net_kwargs: {exc!r}") from None


def convert_original_state_dict(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Original release keys -> ours: the same names, minus the encoder's ImageNet heads."""
    drop = ("encoder.head.", "encoder.head_dist.", "encoder.pre_logits.")
    return {k: v for k, v in state.items() if not k.startswith(drop)}


# ----------------------------------------------------------------------- mmsegmentation

_MMSEG_BLOCK_RULES = (
    ("ln1.", "norm1."),
    ("ln2.", "norm2."),
    ("attn.attn.in_proj_weight", "attn.qkv.weight"),
    ("attn.attn.in_proj_bias", "attn.qkv.bias"),
    ("attn.attn.out_proj.", "attn.proj."),
    ("ffn.layers.0.0.", "mlp.fc1."),
    ("ffn.layers.1.", "mlp.fc2."),
)


def is_mmseg_state_dict(state: dict[str, torch.Tensor]) -> bool:
    """True for an mmsegmentation Segmenter (``backbone.*`` + ``decode_head.cls_emb``)."""
    return "decode_head.cls_emb" in state and any(k.startswith("backbone.") for k in state)


def _mmseg_block_key(rest: str) -> str:
    for old, new in _MMSEG_BLOCK_RULES:
        if rest.startswith(old):
            return new + rest[len(old) :]
    return rest


def convert_mmseg_state_dict(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """mmsegmentation Segmenter keys -> ours.

    ``nn.MultiheadAttention``'s ``in_proj`` stacks q, k, v exactly like timm's ``qkv``;
    ``patch_proj`` / ``classes_proj`` are bias-free ``nn.Linear`` (``x @ W.T``), the original's
    are matrices applied as ``x @ P``, hence the transpose. ``decode_head.conv_seg`` (unused
    by the mask head) and auxiliary heads are dropped.
    """
    out: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        if key.startswith("backbone."):
            rest = key[len("backbone.") :]
            if rest.startswith("layers."):
                _, index, tail = rest.split(".", 2)
                out[f"encoder.blocks.{index}.{_mmseg_block_key(tail)}"] = value
            elif rest.startswith("patch_embed.projection."):
                out["encoder.patch_embed.proj." + rest.split(".")[-1]] = value
            elif rest.startswith("ln1."):
                out["encoder.norm." + rest.split(".")[-1]] = value
            elif rest in ("cls_token", "pos_embed"):
                out["encoder." + rest] = value
        elif key.startswith("decode_head."):
            rest = key[len("decode_head.") :]
            if rest.startswith("layers."):
                _, index, tail = rest.split(".", 2)
                out[f"decoder.blocks.{index}.{_mmseg_block_key(tail)}"] = value
            elif rest.startswith("dec_proj."):
                out["decoder.proj_dec." + rest.split(".")[-1]] = value
            elif rest == "patch_proj.weight":
                out["decoder.proj_patch"] = value.t().contiguous()
            elif rest == "classes_proj.weight":
                out["decoder.proj_classes"] = value.t().contiguous()
            elif rest.split(".")[0] in ("cls_emb", "decoder_norm", "mask_norm"):
                out["decoder." + rest] = value
    return out


def _count_layers(state: dict[str, torch.Tensor], prefix: str) -> int:
    pattern = re.compile(re.escape(prefix) + r"(\d+)\.")
    indices = {int(m.group(1)) for k in state if (m := pattern.match(k))}
    return max(indices) + 1 if indices else 0


def _heads_from_config_text(meta: dict[str, Any] | None, section: str) -> int | None:
    """``num_heads`` of one section (``backbone=dict(...)``) of mmseg's stored config text."""
    meta = meta or {}
    text = meta.get("cfg") or meta.get("config") or ""
    if not isinstance(text, str):
        return None
    start = re.search(section + r"\s*=\s*dict\(", text)
    if start is None:
        return None
    depth, end = 1, start.end()
    while end < len(text) and depth:  # the matching parenthesis: sections nest dicts
        depth += {"(": 1, ")": -1}.get(text[end], 0)
        end += 1
    # Only this section's own keys: drop the nested dict(...) calls first.
    scope = text[start.end() : end]
    while re.search(r"dict\([^()]*\)", scope):
        scope = re.sub(r"dict\([^()]*\)", "", scope)
    heads = re.search(r"\bnum_heads\s*=\s*(\d+)", scope)
    return int(heads.group(1)) if heads else None


def config_from_mmseg(
    state: dict[str, torch.Tensor], meta: dict[str, Any] | None = None, where: str = "checkpoint"
) -> SegmenterConfig:
    """Infer the architecture of an mmsegmentation Segmenter from its tensor shapes.

    Heads are not in the shapes: they are read from the config text mmseg stores in the
    checkpoint's ``meta`` (``num_heads=`` of ``backbone`` / ``decode_head``), else width / 64
    (true of all of mmseg's Segmenter configs: ViT-T 3, S 6, B 12, L 16). The
    training grid is the square root of the position-embedding count. mmseg's encoder uses
    LayerNorm eps 1e-6 and bicubic position-embedding resizing, its head eps 1e-5.
    """
    try:
        width = int(state["backbone.cls_token"].shape[-1])
        patch = int(state["backbone.patch_embed.projection.weight"].shape[-1])
        tokens = int(state["backbone.pos_embed"].shape[1]) - 1
        n_cls = int(state["decode_head.cls_emb"].shape[1])
    except KeyError as exc:
        raise FewshotError(where, f"mmsegmentation Segmenter without {exc}") from None
    side = int(round(tokens**0.5))
    if side * side != tokens:
        raise FewshotError(where, f"cannot infer a square training grid from {tokens} tokens")
    mlp = state.get("backbone.layers.0.ffn.layers.0.0.weight")
    encoder_heads = _heads_from_config_text(meta, "backbone") or max(1, width // 64)
    decoder_heads = _heads_from_config_text(meta, "decode_head") or max(1, width // 64)
    return SegmenterConfig(
        encoder="vit_base_patch16_224",
        n_cls=n_cls,
        image_size=(side * patch, side * patch),
        encoder_kwargs={
            "embed_dim": width,
            "depth": _count_layers(state, "backbone.layers."),
            "num_heads": encoder_heads,
            "patch_size": patch,
            "mlp_ratio": (mlp.shape[0] / width) if mlp is not None else 4.0,
        },
        drop_path_rate=0.0,
        decoder_layers=_count_layers(state, "decode_head.layers."),
        decoder_heads=decoder_heads,
        encoder_norm_eps=1e-6,
        decoder_norm_eps=1e-5,
        pos_embed_interpolation="bicubic",
    )


# ----------------------------------------------------------------------- loading into a model


def load_segmenter_state(
    model: Segmenter, state: dict[str, torch.Tensor], where: str | os.PathLike[str]
) -> None:
    """Load a full Segmenter state dict (our names); any mismatch is a FewshotError."""
    result = model.load_state_dict(state, strict=False)
    problems = []
    if result.missing_keys:
        problems.append(f"missing {', '.join(result.missing_keys[:5])}")
    if result.unexpected_keys:
        problems.append(f"unexpected {', '.join(result.unexpected_keys[:5])}")
    if problems:
        raise FewshotError(where, "weights do not fit the model: " + "; ".join(problems))


def _offline_message(name: str) -> str:
    hub_id = _hub_id(name)
    where = f" (Hugging Face hub {hub_id})" if hub_id else ""
    return (
        f"cannot get its pretrained weights{where}: no network and not in the Hugging Face "
        "cache; download the weights file (.npz, .safetensors or .pth) elsewhere, copy it "
        "e.g. to weights/ and set 'pretrained: weights/FILE' in the model config (or --set "
        "model.pretrained=PATH), or 'pretrained: false' to train from scratch"
    )


def load_pretrained_encoder(model: Segmenter, pretrained: bool | str | os.PathLike[str]) -> None:
    """Put pretrained weights into ``model.encoder``.

    Args:
        model: a freshly built Segmenter.
        pretrained: False (keep the random initialisation), True (timm's weights for
            ``model.config.encoder``, downloaded by timm), or a path to a ``.npz`` (timm's
            JAX format), ``.safetensors`` or ``.pth`` file of a timm-named ViT state dict (a
            ``encoder.`` / ``backbone.`` prefix and mmseg names are accepted).

    Raises:
        FewshotError: unreadable or unfitting file; weights unreachable offline (the message
            says where to put the file).
    """
    if pretrained is False or pretrained is None:
        return
    if pretrained is True:
        _load_from_timm(model)
        return
    path = Path(pretrained)
    if not path.is_file():
        raise FewshotError(path, "no such pretrained weights file")
    if path.suffix == ".npz":
        from timm.models.vision_transformer import _load_weights

        try:
            _load_weights(model.encoder, str(path))
        except (KeyError, ValueError, RuntimeError, OSError) as exc:
            raise FewshotError(path, f"not a timm JAX ViT .npz: {exc}") from None
        return
    if path.suffix not in WEIGHT_SUFFIXES:
        raise FewshotError(
            path, f"unknown weights format (use one of {', '.join(WEIGHT_SUFFIXES)})"
        )
    state = unwrap_state_dict(read_state_file(path))
    if is_mmseg_state_dict(state) or any(k.startswith("backbone.layers.") for k in state):
        state = {
            k.removeprefix("encoder."): v
            for k, v in convert_mmseg_state_dict(state).items()
            if k.startswith("encoder.")
        }
    else:
        for prefix in ("encoder.", "backbone."):
            if any(k.startswith(prefix) for k in state):
                state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
                break
    _load_encoder_state(model, state, path)


def _load_encoder_state(model: Segmenter, state: dict[str, torch.Tensor], where: Any) -> None:
    from timm.models.vision_transformer import checkpoint_filter_fn

    state = {
        k: v for k, v in state.items() if not k.startswith(("head.", "head_dist.", "fc_norm."))
    }
    try:
        # timm's filter resizes position embeddings and patch kernels to this model's grid.
        state = checkpoint_filter_fn(state, model.encoder)
    except (KeyError, RuntimeError, ValueError) as exc:
        raise FewshotError(
            where, f"weights do not fit encoder {model.config.encoder}: {exc}"
        ) from None
    state = {k: v for k, v in state.items() if not k.startswith("head")}
    try:
        result = model.encoder.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise FewshotError(
            where, f"weights do not fit encoder {model.config.encoder}: {first}"
        ) from None
    if result.missing_keys:
        raise FewshotError(
            where, f"weights lack encoder parameters: {', '.join(result.missing_keys[:5])}"
        )


HUB_CACHE_DIR: str | None = None
"""Hugging Face cache to look in (None: huggingface_hub's default, ``$HF_HUB_CACHE``)."""

_HUB_FILES = ("model.safetensors", "pytorch_model.bin", "open_clip_pytorch_model.bin")


def _hub_id(name: str) -> str | None:
    import timm

    try:
        cfg = timm.models.get_pretrained_cfg(name)
    except Exception:  # an unknown tag: no hub id
        return None
    return getattr(cfg, "hf_hub_id", None) if cfg is not None else None


def _cached_hub_file(hub_id: str) -> Path | None:
    """The weights file of ``hub_id`` in the local Hugging Face cache, if it is there."""
    from huggingface_hub import try_to_load_from_cache

    for filename in _HUB_FILES:
        found = try_to_load_from_cache(hub_id, filename, cache_dir=HUB_CACHE_DIR)
        if isinstance(found, str):
            return Path(found)
    return None


def _network_reachable(host: str = "huggingface.co", timeout: float = 3.0) -> bool:
    """A quick TCP check, so that an offline machine fails at once instead of after the
    hub client's minute of retries."""
    import socket

    try:
        with socket.create_connection((host, 443), timeout=timeout):
            return True
    except OSError:
        return False


def _load_from_timm(model: Segmenter) -> None:
    """timm's pretrained weights for the encoder name: from the local Hugging Face cache when
    they are there, else downloaded by timm, else a FewshotError saying where to put them."""
    import timm

    config = model.config
    hub_id = _hub_id(config.encoder)
    if hub_id is not None:
        cached = _cached_hub_file(hub_id)
        if cached is not None:
            _load_encoder_state(model, unwrap_state_dict(read_state_file(cached)), cached)
            return
    if not _network_reachable():
        raise FewshotError(config.encoder, _offline_message(config.encoder))
    try:
        source = timm.create_model(
            config.encoder,
            pretrained=True,
            num_classes=0,
            global_pool="",
            img_size=tuple(config.image_size),
            **config.encoder_kwargs,
        )
    except Exception:  # hub / network / cache errors come in many types
        raise FewshotError(config.encoder, _offline_message(config.encoder)) from None
    _load_encoder_state(model, source.state_dict(), config.encoder)
