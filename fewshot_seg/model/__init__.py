"""Segmenter (ViT encoder + mask transformer decoder): architecture, weights, checkpoints."""

from fewshot_seg.model.io import CheckpointScale, checkpoint_scale, load_model, save_checkpoint
from fewshot_seg.model.segmenter import MaskTransformer, Segmenter, SegmenterConfig, build_model

__all__ = [
    "CheckpointScale",
    "MaskTransformer",
    "Segmenter",
    "SegmenterConfig",
    "build_model",
    "checkpoint_scale",
    "load_model",
    "save_checkpoint",
]
