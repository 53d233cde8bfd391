"""Importing an mmsegmentation Segmenter checkpoint (mmseg 0.x and 1.x).

The layouts read: a plain ``{"state_dict", "meta"}`` checkpoint, and the Runner's own
``iter_N.pth`` / ``best_mIoU_iter_N.pth`` (read by :func:`fewshot_seg.model.pth.read_pth`,
which binds mmengine's logging objects to inert placeholders). Only the state dict and the
config text mmseg stores in ``meta["cfg"]`` (1.x) or ``meta["config"]`` (0.x) are used.

- Weights: ``backbone.*`` is mmseg's own ViT (``layers.N.ln1``, ``attn.attn.in_proj_weight``,
  ``ffn.layers.0.0``, ...), ``decode_head.*`` its ``SegmenterMaskTransformerHead``
  (``dec_proj``, ``patch_proj`` / ``classes_proj`` as bias-free ``nn.Linear``, ...);
  :func:`fewshot_seg.model.mmseg_keys.convert_mmseg_state_dict` maps them onto this
  project's names. mmseg >= 1.2 builds
  the patch embedding without a bias (``patch_bias=False``): a missing bias is a zero bias.
- Config text: parsed as Python syntax (never executed) by :func:`read_config_text`: heads,
  LayerNorm eps, position-embedding interpolation and training size of the backbone and
  head, the input normalisation (``data_preprocessor`` mean / std / ``bgr_to_rgb``, or 0.x's
  ``img_norm_cfg``) and the slide-inference crop / stride of ``test_cfg``. Without it: the
  shapes, width / 64 heads and the Segmenter configs' values (eps 1e-6, bicubic, mean = std
  = 127.5).
- The model keeps mmseg's inference rules (``origin: mmseg``, see
  :data:`fewshot_seg.model.segmenter.ORIGINS`).
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path
from typing import Any

import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import ontology_from_dict
from fewshot_seg.model.mmseg_keys import convert_mmseg_state_dict
from fewshot_seg.model.segmenter import Segmenter, SegmenterConfig
from fewshot_seg.model.weights import load_segmenter_state

# ----------------------------------------------------------------------- the config text


class _NotLiteral(ValueError):
    """A config value that is not a plain literal (an expression, a call other than dict)."""


def _literal(node: ast.AST) -> Any:
    """The value of a literal / ``dict(...)`` expression; anything else is _NotLiteral."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if node.args or any(k.arg is None for k in node.keywords):
            raise _NotLiteral(ast.dump(node)[:60])
        return {k.arg: _literal(k.value) for k in node.keywords}
    if isinstance(node, ast.Dict):
        keys = [k for k in node.keys if k is not None]
        if len(keys) != len(node.keys):  # ``{**other}``: an unpacking, not a literal
            raise _NotLiteral(ast.dump(node)[:60])
        return {_literal(k): _literal(v) for k, v in zip(keys, node.values, strict=True)}
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise _NotLiteral(ast.dump(node)[:60]) from None


def read_config_text(text: str, where: str | os.PathLike[str] = "meta.cfg") -> dict[str, Any]:
    """The top-level assignments of an mm-style config text (``Config.pretty_text``).

    The text is parsed, never executed: ``name = <literal or dict(...)>`` assignments are
    read; others (expressions, lambdas) are left out.

    Raises:
        FewshotError: text that is not Python syntax.
    """
    try:
        tree = ast.parse(text)
    except SyntaxError as exc:
        raise FewshotError(where, f"config text is not readable Python: {exc.msg}") from None
    values: dict[str, Any] = {}
    for statement in tree.body:
        if (
            isinstance(statement, ast.Assign)
            and len(statement.targets) == 1
            and isinstance(statement.targets[0], ast.Name)
        ):
            try:
                values[statement.targets[0].id] = _literal(statement.value)
            except _NotLiteral:
                continue
    return values


def _section(parent: dict[str, Any], key: str) -> dict[str, Any]:
    """``parent[key]`` when it is a mapping, else an empty one."""
    value = parent.get(key)
    return value if isinstance(value, dict) else {}


def _stored_config(meta: dict[str, Any], where: str | os.PathLike[str]) -> dict[str, Any]:
    text = meta.get("cfg") or meta.get("config")
    return read_config_text(text, where) if isinstance(text, str) else {}


def _pair(value: Any, name: str, where: Any) -> tuple[int, int]:
    if isinstance(value, int):
        return value, value
    try:
        height, width = (int(v) for v in value)
    except (TypeError, ValueError):
        raise FewshotError(where, f"config {name} is not a size: {value!r}") from None
    return height, width


_UNSUPPORTED_BACKBONE = {
    "with_cls_token": True,
    "patch_norm": False,
    "pre_norm": False,
    "final_norm": True,
    "output_cls_token": False,
    "num_fcs": 2,
}
"""Backbone options the encoder reproduces only at these values (mmseg's Segmenter's)."""


def _check_backbone(backbone: dict[str, Any], layers: int, where: Any) -> None:
    kind = backbone.get("type", "VisionTransformer")
    if kind != "VisionTransformer":
        raise FewshotError(where, f"backbone {kind!r} is not mmseg's VisionTransformer")
    for key, expected in _UNSUPPORTED_BACKBONE.items():
        if key in backbone and backbone[key] != expected:
            raise FewshotError(
                where, f"backbone {key}={backbone[key]!r} is not supported (only {expected!r})"
            )
    out = backbone.get("out_indices", -1)
    if out not in (-1, layers - 1, [layers - 1], (layers - 1,)):
        raise FewshotError(where, f"backbone out_indices={out!r}: only the last layer is read")
    _check_activation(backbone, "backbone", where)


def _check_activation(section: dict[str, Any], name: str, where: Any) -> None:
    act = (section.get("act_cfg") or {}).get("type", "GELU")
    if act != "GELU":
        raise FewshotError(where, f"{name} act_cfg {act!r} is not supported (GELU only)")


def _normalisation(
    cfg: dict[str, Any], model: dict[str, Any]
) -> tuple[tuple[float, ...], tuple[float, ...], bool] | None:
    """(mean, std) in [0, 1] units and whether the network sees RGB, or None if not stored."""
    pre = model.get("data_preprocessor") or cfg.get("data_preprocessor")
    if isinstance(pre, dict) and "mean" in pre and "std" in pre:
        # mmseg decodes images as BGR; either flag reverses the channels (both default off).
        rgb = bool(pre.get("bgr_to_rgb") or pre.get("rgb_to_bgr"))
        values = pre
    elif isinstance(cfg.get("img_norm_cfg"), dict):  # mmseg 0.x
        values = cfg["img_norm_cfg"]
        rgb = bool(values.get("to_rgb", True))
    else:
        return None
    mean = tuple(float(v) / 255.0 for v in values["mean"])
    std = tuple(float(v) / 255.0 for v in values["std"])
    return mean, std, rgb


def config_from_mmseg(
    state: dict[str, torch.Tensor],
    meta: dict[str, Any] | None = None,
    where: str | os.PathLike[str] = "checkpoint",
) -> tuple[SegmenterConfig, bool]:
    """The architecture and inference settings of an mmsegmentation Segmenter.

    Args:
        state: its state dict (mmseg names).
        meta: the checkpoint's ``meta`` (its config text gives what the shapes do not).
        where: the checkpoint, for errors.

    Returns:
        the config (``origin: mmseg``) and whether the network was trained on BGR input
        (``bgr_to_rgb=False``); mean / std are in the network's channel order then.

    Raises:
        FewshotError: a missing tensor, or options the model cannot reproduce, named.
    """
    cfg = _stored_config(meta or {}, where)
    model = _section(cfg, "model")
    backbone = _section(model, "backbone")
    head = _section(model, "decode_head")
    try:
        width = int(state["backbone.cls_token"].shape[-1])
        patch = int(state["backbone.patch_embed.projection.weight"].shape[-1])
        tokens = int(state["backbone.pos_embed"].shape[1]) - 1
        num_classes = int(state["decode_head.cls_emb"].shape[1])
        decoder_width = int(state["decode_head.cls_emb"].shape[-1])
    except KeyError as exc:
        raise FewshotError(where, f"mmsegmentation Segmenter without {exc}") from None
    layers = _count_layers(state, "backbone.layers.")
    _check_backbone(backbone, layers, where)
    if head.get("type", "SegmenterMaskTransformerHead") != "SegmenterMaskTransformerHead":
        raise FewshotError(where, f"decode head {head['type']!r} is not Segmenter's mask head")
    _check_activation(head, "decode_head", where)
    if "img_size" in backbone:
        size = _pair(backbone["img_size"], "backbone.img_size", where)
    else:
        side = int(round(tokens**0.5))
        size = (side * patch, side * patch)
    if (size[0] // patch) * (size[1] // patch) != tokens:
        raise FewshotError(where, f"{tokens} position embeddings do not fit a {size} grid")
    interpolation = backbone.get("interpolate_mode", "bicubic")
    if interpolation not in ("bilinear", "bicubic"):
        raise FewshotError(where, f"backbone interpolate_mode {interpolation!r} is not supported")
    mlp = state.get("backbone.layers.0.ffn.layers.0.0.weight")
    head_mlp = state.get("decode_head.layers.0.ffn.layers.0.0.weight")
    values: dict[str, Any] = {}
    normalisation = _normalisation(cfg, model)
    rgb = True
    if normalisation is not None:
        values["mean"], values["std"], rgb = normalisation
    test_cfg = model.get("test_cfg") or cfg.get("test_cfg") or {}
    if isinstance(test_cfg, dict) and test_cfg.get("mode") == "slide":
        values["slide_window"] = _pair(test_cfg["crop_size"], "test_cfg.crop_size", where)
        values["slide_stride"] = _pair(test_cfg["stride"], "test_cfg.stride", where)
    # Without a config: mmseg's Segmenter configs (LN eps 1e-6 in the backbone).
    backbone_eps = (backbone.get("norm_cfg") or {}).get("eps", 1e-5 if backbone else 1e-6)
    config = SegmenterConfig(
        encoder="vit_base_patch16_224",
        n_cls=num_classes,
        image_size=size,
        encoder_kwargs={
            "embed_dim": width,
            "depth": layers,
            "num_heads": int(backbone.get("num_heads") or max(1, width // 64)),
            "patch_size": patch,
            "mlp_ratio": (mlp.shape[0] / width) if mlp is not None else 4.0,
            "qkv_bias": "backbone.layers.0.attn.attn.in_proj_bias" in state,
        },
        drop_path_rate=0.0,
        decoder_layers=_count_layers(state, "decode_head.layers."),
        decoder_heads=int(head.get("num_heads") or max(1, decoder_width // 64)),
        decoder_mlp_ratio=(head_mlp.shape[0] / decoder_width) if head_mlp is not None else 4.0,
        decoder_dropout=0.0,
        decoder_width=decoder_width if decoder_width != width else None,
        encoder_norm_eps=float(backbone_eps),
        decoder_norm_eps=float((head.get("norm_cfg") or {}).get("eps", 1e-5)),
        pos_embed_interpolation=interpolation,
        origin="mmseg",
        **values,
    )
    return config, not rgb


def _count_layers(state: dict[str, torch.Tensor], prefix: str) -> int:
    pattern = re.compile(re.escape(prefix) + r"(\d+)\.")
    indices = {int(m.group(1)) for k in state if (m := pattern.match(k))}
    return max(indices) + 1 if indices else 0


def load_mmseg(path: Path, data: dict[str, Any], state: dict[str, torch.Tensor]) -> Segmenter:
    """A :class:`Segmenter` from an mmseg checkpoint's top-level dict and its state dict.

    A network trained on BGR input (``bgr_to_rgb=False``) takes RGB here: the patch
    embedding's input channels and mean / std are reversed, which is exact (the embedding is
    linear in the channels), so every caller keeps feeding RGB.
    """
    meta = _section(data, "meta")
    config, bgr = config_from_mmseg(state, meta, path)
    converted = convert_mmseg_state_dict(state, path)
    if bgr:
        kernel = converted["encoder.patch_embed.proj.weight"]
        converted["encoder.patch_embed.proj.weight"] = kernel.flip(1).contiguous()
        config.mean, config.std = config.mean[::-1], config.std[::-1]
    model = Segmenter(config)
    load_segmenter_state(model, converted, path)
    dataset_meta = _section(meta, "dataset_meta")
    classes = dataset_meta.get("classes") or meta.get("CLASSES")
    if classes and len(classes) == model.n_cls:
        model.ontology = ontology_from_dict(
            {"name": path.stem, "classes": [{"name": str(c)} for c in classes]}, path
        )
    return model
