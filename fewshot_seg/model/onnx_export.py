"""`fewshot export --onnx`: a checkpoint as an ONNX graph with dynamic batch, height, width.

The graph takes normalised float32 images (B, 3, H, W) (mean / std in the model's metadata)
and returns logits (B, C, H, W), like ``model(x)``. Segmenter's forward decides in Python
whether to pad and whether to resize position embeddings, which a trace would freeze for
the example size; the exported wrapper therefore pads every input to the patch size itself
(a pad of 0 is a no-op) and the example has a patch grid other than the model's native one,
so the traced graph resizes the embeddings for every size (a resize to the same grid is the
identity). The masks are brought to the input size by the rule of the checkpoint's origin
(``Segmenter.upsample_masks``: pad-and-crop, or straight to H x W for an mmseg checkpoint);
the origin is in the graph's metadata. The result is checked against onnxruntime, where
installed, on sizes that need padding and on the native grid.

One mmseg rule cannot be traced: mmseg keeps the position embeddings of a grid with as many
patches as the training grid but another shape (a 2 x 8 grid of a 4 x 4 model). The graph
resizes them there; :attr:`ExportResult.notes` says so for an mmseg checkpoint.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from fewshot_seg.core.atomic import atomic_path
from fewshot_seg.core.errors import FewshotError

if TYPE_CHECKING:
    from fewshot_seg.model.segmenter import Segmenter

TOLERANCE = 1e-4
"""Largest accepted |logits(onnxruntime) - logits(torch)| (float32)."""


class PaddedSegmenter(torch.nn.Module):
    """``model`` with the padding to the patch size done in traceable tensor arithmetic."""

    def __init__(self, model: Segmenter) -> None:
        super().__init__()
        self.model = model
        self.patch = tuple(int(p) for p in model.patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised float32 -> (B, C, H, W) logits, any H, W."""
        height, width = x.shape[2], x.shape[3]
        pad_h = (self.patch[0] - height % self.patch[0]) % self.patch[0]
        pad_w = (self.patch[1] - width % self.patch[1]) % self.patch[1]
        padded = F.pad(x, (0, pad_w, 0, pad_h))
        tokens, grid = self.model.encode(padded)
        masks = self.model.decoder(tokens, grid)
        return self.model.upsample_masks(masks, (padded.shape[2], padded.shape[3]), (height, width))


@dataclass
class ExportResult:
    """The file written and, when onnxruntime ran, the largest logit difference per size."""

    path: Path
    checked: dict[str, float]
    notes: list[str] = field(default_factory=list)

    @property
    def max_abs_diff(self) -> float | None:
        """The largest logit difference over the checked sizes; None when nothing was checked."""
        return max(self.checked.values()) if self.checked else None


def example_size(model: Segmenter) -> tuple[int, int]:
    """An input (H, W), multiple of the patch, whose grid differs from the native grid."""
    ph, pw = (int(p) for p in model.patch_size)
    gh, gw = (int(g) for g in model.grid_size)
    return ph * (gh + 1), pw * (gw + 2)


def check_sizes(model: Segmenter) -> list[tuple[int, int]]:
    """(H, W) sizes the export is checked on: native grid, padded odd sizes, wide."""
    ph, pw = (int(p) for p in model.patch_size)
    gh, gw = (int(g) for g in model.grid_size)
    return [(ph * gh, pw * gw), (ph * gh + 3, pw * (gw + 1) - 5), (ph * 2 + 1, pw * (gw + 3))]


def export_onnx(
    checkpoint: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    opset: int = 17,
    *,
    check: bool = True,
) -> ExportResult:
    """Write ``dst`` (.onnx) from a checkpoint and check it against onnxruntime.

    Args:
        checkpoint: anything :func:`fewshot_seg.model.load_model` reads.
        dst: the ONNX file, written atomically.
        opset: ONNX opset version.
        check: compare with onnxruntime (when installed) on :func:`check_sizes`.

    Returns:
        the path and the max |difference| of the logits per checked size (empty when
        onnxruntime is absent or ``check`` is off).

    Raises:
        FewshotError: a bad checkpoint, a missing ``onnx`` package, or logits that differ by
            more than :data:`TOLERANCE`.
    """
    from fewshot_seg.model import load_model

    dst = Path(dst)
    if dst.suffix != ".onnx":
        raise FewshotError(dst, "the ONNX file must end in .onnx")
    try:
        import onnx
    except ImportError:
        raise FewshotError("--onnx", "needs the onnx package: pip install onnx") from None
    model = load_model(checkpoint).float().eval()
    wrapper = PaddedSegmenter(model).eval()
    example = torch.zeros((1, 3, *example_size(model)))
    axes = {0: "batch", 2: "height", 3: "width"}
    with atomic_path(dst) as tmp:
        with warnings.catch_warnings():
            # The trace warns about Python bools and ints taken from shapes: by the design
            # above those branches are the same for every size.
            warnings.simplefilter("ignore")
            torch.onnx.export(
                wrapper,
                (example,),
                str(tmp),
                input_names=["image"],
                output_names=["logits"],
                dynamic_axes={"image": axes, "logits": axes},
                opset_version=opset,
                dynamo=False,
            )
        graph = onnx.load(str(tmp))
        ontology = getattr(model, "ontology", None)
        metadata = {
            "classes": json.dumps(list(ontology.classes) if ontology is not None else []),
            "mean": json.dumps(list(model.config.mean)),
            "std": json.dumps(list(model.config.std)),
            "origin": model.config.origin,
            "input": "float32 (B, 3, H, W): RGB / 255, minus mean, over std",
            "output": "float32 (B, C, H, W) logits; softmax over C, then the 0.5 rule",
        }
        for key, value in metadata.items():
            entry = graph.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.save(graph, str(tmp))
        checked = _check_with_onnxruntime(model, tmp) if check else {}
    notes = []
    if model.config.origin == "mmseg":
        grid = "x".join(str(g) for g in model.grid_size)
        notes.append(
            f"mmseg checkpoint: on a patch grid of as many patches as its {grid} training "
            "grid but another shape, the graph resizes the position embeddings where mmseg "
            "(and torch here) keeps them"
        )
    return ExportResult(dst, checked, notes)


def _check_with_onnxruntime(model: Segmenter, path: Path) -> dict[str, float]:
    try:
        import onnxruntime  # type: ignore[import-untyped]  # ships no type information
    except ImportError:
        return {}
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    generator = torch.Generator().manual_seed(0)
    checked: dict[str, float] = {}
    for batch, (height, width) in zip((1, 2, 1), check_sizes(model), strict=True):
        x = torch.randn((batch, 3, height, width), generator=generator)
        with torch.inference_mode():
            reference = model(x).numpy()
        (logits,) = session.run(["logits"], {"image": x.numpy()})
        if logits.shape != reference.shape:
            raise FewshotError(path, f"ONNX logits {logits.shape}, torch {reference.shape}")
        diff = float(np.abs(logits - reference).max())
        checked[f"{batch}x{height}x{width}"] = diff
        if diff > TOLERANCE:
            raise FewshotError(
                path, f"ONNX logits differ from torch by {diff:.2e} at {height}x{width}"
            )
    return checked
