"""mmsegmentation's Segmenter parameter names mapped onto this project's.

``backbone.*`` is mmseg's own ViT (``layers.N.ln1``, ``attn.attn.in_proj_weight``,
``ffn.layers.0.0``, ...), ``decode_head.*`` its ``SegmenterMaskTransformerHead``. Used by the
checkpoint importer (:mod:`fewshot_seg.model.import_mmseg`) and by pretrained encoders read
from an mmseg checkpoint (:mod:`fewshot_seg.model.weights`).
"""

from __future__ import annotations

import os

import torch

from fewshot_seg.core.errors import FewshotError

_BLOCK_RULES = (
    ("ln1.", "norm1."),
    ("ln2.", "norm2."),
    ("attn.attn.in_proj_weight", "attn.qkv.weight"),
    ("attn.attn.in_proj_bias", "attn.qkv.bias"),
    ("attn.attn.out_proj.", "attn.proj."),
    ("ffn.layers.0.0.", "mlp.fc1."),
    ("ffn.layers.1.", "mlp.fc2."),
)

PATCH_BIAS = "backbone.patch_embed.projection.bias"

DROPPED_PREFIXES = ("decode_head.conv_seg.", "auxiliary_head.")
"""Parameters the mask head does not use (``conv_seg``) and training-only heads."""


def is_mmseg_state_dict(state: dict[str, torch.Tensor]) -> bool:
    """True for an mmsegmentation Segmenter (``backbone.*`` + ``decode_head.cls_emb``)."""
    return "decode_head.cls_emb" in state and any(k.startswith("backbone.") for k in state)


def _block_key(rest: str) -> str | None:
    for old, new in _BLOCK_RULES:
        if rest.startswith(old):
            return new + rest[len(old) :]
    return None


def _mapped_key(key: str) -> str | None:
    """Our name of one mmseg parameter; None for a name this importer does not know."""
    section, _, rest = key.partition(".")
    ours = {"backbone": "encoder", "decode_head": "decoder"}.get(section)
    if ours is None:
        return None
    if rest.startswith("layers."):
        _, index, tail = rest.split(".", 2)
        block = _block_key(tail)
        return f"{ours}.blocks.{index}.{block}" if block else None
    if section == "backbone":
        fixed = {
            "cls_token": "encoder.cls_token",
            "pos_embed": "encoder.pos_embed",
            "patch_embed.projection.weight": "encoder.patch_embed.proj.weight",
            "patch_embed.projection.bias": "encoder.patch_embed.proj.bias",
            "ln1.weight": "encoder.norm.weight",
            "ln1.bias": "encoder.norm.bias",
        }
        return fixed.get(rest)
    fixed = {
        "cls_emb": "decoder.cls_emb",
        "dec_proj.weight": "decoder.proj_dec.weight",
        "dec_proj.bias": "decoder.proj_dec.bias",
        "patch_proj.weight": "decoder.proj_patch",
        "classes_proj.weight": "decoder.proj_classes",
        "decoder_norm.weight": "decoder.decoder_norm.weight",
        "decoder_norm.bias": "decoder.decoder_norm.bias",
        "mask_norm.weight": "decoder.mask_norm.weight",
        "mask_norm.bias": "decoder.mask_norm.bias",
    }
    return fixed.get(rest)


def convert_mmseg_state_dict(
    state: dict[str, torch.Tensor], where: str | os.PathLike[str] = "checkpoint"
) -> dict[str, torch.Tensor]:
    """Mmsegmentation Segmenter keys -> ours.

    ``nn.MultiheadAttention``'s ``in_proj`` stacks q, k, v exactly like timm's ``qkv``;
    ``patch_proj`` / ``classes_proj`` are bias-free ``nn.Linear`` (``x @ W.T``), ours are
    matrices applied as ``x @ P``, hence the transpose. A missing patch-embedding bias
    (mmseg >= 1.2's ``patch_bias=False``) is a zero bias. ``decode_head.conv_seg`` and
    auxiliary heads (:data:`DROPPED_PREFIXES`) are dropped.

    Raises:
        FewshotError: a parameter this importer does not know, named.
    """
    out: dict[str, torch.Tensor] = {}
    unknown = []
    for key, value in state.items():
        if key.startswith(DROPPED_PREFIXES):
            continue
        mapped = _mapped_key(key)
        if mapped is None:
            unknown.append(key)
            continue
        if mapped in ("decoder.proj_patch", "decoder.proj_classes"):
            value = value.t().contiguous()
        out[mapped] = value
    if unknown:
        raise FewshotError(
            where,
            f"mmsegmentation parameters this importer does not know: {', '.join(unknown[:5])}"
            " (supported: mmseg's VisionTransformer + SegmenterMaskTransformerHead)",
        )
    weight = state.get("backbone.patch_embed.projection.weight")
    if PATCH_BIAS not in state and weight is not None:
        out["encoder.patch_embed.proj.bias"] = weight.new_zeros(weight.shape[0])
    return out
