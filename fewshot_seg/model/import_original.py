"""Importing an original Segmenter release (rstrudel/segmenter).

It stores ``{"model": state_dict}`` in ``checkpoint.pth`` with ``variant.yml`` beside it
(``net_kwargs``: the architecture and normalisation); its encoder uses timm's parameter names
and its decoder those of :class:`~fewshot_seg.model.mask_transformer.MaskTransformer`, so
the weights load without renaming. The model keeps the release's inference rules
(``origin: segmenter``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import yaml

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.model.segmenter import IMAGENET_MEAN_STD, VIT_MEAN_STD, Segmenter, SegmenterConfig
from fewshot_seg.model.weights import load_segmenter_state, unwrap_state_dict


class _TupleSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus the one Python tag ``yaml.dump`` writes into ``variant.yml``."""


_TupleSafeLoader.add_constructor(
    "tag:yaml.org,2002:python/tuple",
    # The stubs take only a SequenceNode; PyYAML checks the node itself (a ConstructorError,
    # a YAMLError, for a tagged scalar or mapping).
    lambda loader, node: tuple(loader.construct_sequence(node, deep=True)),  # type: ignore[arg-type]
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
            origin="segmenter",
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FewshotError(where, f"bad net_kwargs: {exc!r}") from None


def convert_original_state_dict(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Original release keys -> ours: the same names, minus the encoder's ImageNet heads."""
    drop = ("encoder.head.", "encoder.head_dist.", "encoder.pre_logits.")
    return {k: v for k, v in state.items() if not k.startswith(drop)}


def load_original(checkpoint: Path, variant_path: Path, data: dict[str, Any]) -> Segmenter:
    """A :class:`Segmenter` from an original release's ``checkpoint.pth`` and ``variant.yml``.

    ``data`` is the checkpoint as read by :func:`~fewshot_seg.model.weights.read_state_file`.
    """
    variant = read_variant(variant_path)
    config = config_from_variant(variant, str(variant_path))
    state = convert_original_state_dict(unwrap_state_dict(data))
    model = Segmenter(config)
    load_segmenter_state(model, state, checkpoint)
    return model
