"""Segmenter (ViT encoder + mask transformer decoder): architecture, weights, checkpoints."""

from fewshot_seg.model.io import CheckpointScale, checkpoint_scale, load_model, save_checkpoint
from fewshot_seg.model.mask_transformer import MaskTransformer
from fewshot_seg.model.segmenter import Segmenter, SegmenterConfig, build_model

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
