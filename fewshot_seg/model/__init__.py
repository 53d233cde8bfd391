"""Segmenter (ViT encoder + mask transformer decoder): architecture, weights, checkpoints."""

from fewshot_seg.model.io import load_model, save_checkpoint
from fewshot_seg.model.segmenter import MaskTransformer, Segmenter, SegmenterConfig, build_model

__all__ = [
    "MaskTransformer",
    "Segmenter",
    "SegmenterConfig",
    "build_model",
    "load_model",
    "save_checkpoint",
]
