"""Segmenter (ViT encoder + mask transformer decoder): architecture, weights, checkpoints."""

from fewshot_seg.model.io import load_model, save_checkpoint
from fewshot_seg.model.mask_transformer import MaskTransformer
from fewshot_seg.model.segmenter import Segmenter, SegmenterConfig, build_model

__all__ = [
    "MaskTransformer",
    "Segmenter",
    "SegmenterConfig",
    "build_model",
    "load_model",
    "save_checkpoint",
]
