"""Saving and loading Segmenter checkpoints.

This project's checkpoint is ``NAME.safetensors`` (the weights; the model config and ontology
also in its metadata, so the file alone loads) plus ``NAME.yaml`` beside it (the same config
and ontology for people to read). :func:`load_model` also imports, by layout detection, one
module per origin:

- an original Segmenter release: ``checkpoint.pth`` with ``variant.yml`` beside it (or the
  folder holding both): :mod:`fewshot_seg.model.import_original`;
- an mmsegmentation Segmenter ``.pth`` (``backbone.*`` / ``decode_head.*``; plain or the
  Runner's own ``iter_N.pth``): :mod:`fewshot_seg.model.import_mmseg`.

The loaded model's ``config.origin`` says which; it decides its inference rules, and a
checkpoint saved from it keeps them.

A checkpoint of this project also records the image sizes it was trained and validated at
(:class:`CheckpointScale`, the document's ``scale``): the inference commands resize to the
validation one by default, as mmsegmentation's test pipeline takes its scale from the model's
config. A checkpoint written before it was recorded has no ``scale`` and runs at the images'
own size, as it always did.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
import yaml

from fewshot_seg.core.atomic import atomic_path, atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology, ontology_from_dict
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.model.import_mmseg import load_mmseg
from fewshot_seg.model.import_original import load_original
from fewshot_seg.model.mmseg_keys import is_mmseg_state_dict
from fewshot_seg.model.scale import CheckpointScale
from fewshot_seg.model.segmenter import Segmenter, SegmenterConfig
from fewshot_seg.model.weights import (
    SUPPORTED_LAYOUTS,
    load_segmenter_state,
    read_state_file,
    unwrap_state_dict,
)

FORMAT = "fewshot-seg-checkpoint/1"


def checkpoint_document(
    model: Segmenter, ontology: Ontology | None, scale: CheckpointScale | None = None
) -> dict[str, Any]:
    """The YAML / metadata mapping of a checkpoint: format, model config, ontology, scale."""
    document: dict[str, Any] = {
        "format": FORMAT,
        "model": model.config.to_dict(),
        "ontology": ontology.to_dict() if ontology is not None else None,
    }
    if scale is not None:
        document["scale"] = scale.to_dict()
    return document


def save_checkpoint(
    model: torch.nn.Module,
    path: str | os.PathLike[str],
    *,
    ontology: Ontology | None = None,
    scale: CheckpointScale | None = None,
) -> Path:
    """Write ``path`` (.safetensors) and the YAML beside it, each atomically.

    Args:
        model: a :class:`Segmenter`, possibly wrapped (DDP's ``.module`` is unwrapped).
        path: destination ending in ``.safetensors``.
        ontology: the classes the logits index; defaults to ``model.ontology``.
        scale: the sizes it was trained and validated at; defaults to ``model.scale`` (that of
            the checkpoint it was loaded from), None records none.

    Returns:
        the safetensors path. The bytes depend only on the weights and config, so two runs
        that end with the same weights write identical files.
    """
    from safetensors.torch import save_file

    model = getattr(model, "module", model)
    if not isinstance(model, Segmenter):
        raise TypeError("save_checkpoint expects a Segmenter")
    path = Path(path)
    if path.suffix != ".safetensors":
        raise FewshotError(path, "a checkpoint path must end in .safetensors")
    ontology = ontology if ontology is not None else model.ontology
    scale = scale if scale is not None else getattr(model, "scale", None)
    document = checkpoint_document(model, ontology, scale)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"fewshot": json.dumps(document, sort_keys=True)})
    atomic_write_text(path.with_suffix(".yaml"), yaml.safe_dump(document, sort_keys=False))
    return path


def read_checkpoint_document(path: Path) -> dict[str, Any]:
    """The config mapping of a checkpoint of this project (metadata, else the YAML beside)."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for corrupt headers
        raise FewshotError(path, f"not a readable safetensors file: {exc}") from None
    if "fewshot" in metadata:
        try:
            return json.loads(metadata["fewshot"])
        except json.JSONDecodeError:
            raise FewshotError(path, "corrupt checkpoint metadata") from None
    beside = path.with_suffix(".yaml")
    if beside.is_file():
        from fewshot_seg.core.configs import read_yaml_mapping

        return read_yaml_mapping(beside)
    raise FewshotError(path, f"no model config: neither in its metadata nor in {beside.name}")


def _load_ours(path: Path) -> Segmenter:
    from safetensors.torch import load_file

    document = read_checkpoint_document(path)
    if not isinstance(document.get("model"), dict):
        raise FewshotError(path, "checkpoint config has no 'model' mapping")
    model = Segmenter(SegmenterConfig.from_dict(document["model"], str(path)))
    try:
        state = load_file(str(path))
    except Exception as exc:
        raise FewshotError(path, f"not a readable safetensors file: {exc}") from None
    load_segmenter_state(model, state, path)
    if isinstance(document.get("ontology"), dict):
        model.ontology = ontology_from_dict(document["ontology"], path)
    model.scale = document_scale(document, path)
    return model


def document_scale(
    document: dict[str, Any], path: str | os.PathLike[str]
) -> CheckpointScale | None:
    """The ``scale`` a checkpoint document records (None: written before it was recorded)."""
    if document.get("scale") is None:
        return None
    return CheckpointScale.from_dict(document["scale"], path)


def checkpoint_file(path: str | os.PathLike[str]) -> Path:
    """The file :func:`load_model` reads for ``path`` (a run folder gives its best checkpoint).

    Raises:
        FewshotError: a folder without a checkpoint, a missing file.
    """
    path = Path(path)
    if path.is_dir():
        run = RunFolder(path)
        candidates = [
            path / "checkpoint.pth",  # the original Segmenter release's folder
            run.best,
            run.last,
            path / "best.safetensors",  # a run's checkpoints/ folder itself
            path / "last.safetensors",
        ]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise FewshotError(path, "no checkpoint in this folder")
        path = found
    if not path.is_file():
        raise FewshotError(path, "no such checkpoint")
    return path


def checkpoint_scale(path: str | os.PathLike[str]) -> CheckpointScale | None:
    """The sizes a checkpoint was trained and validated at, from its header alone.

    None for a checkpoint that records none: one of this project written before the scale
    was recorded, or an imported origin (an original Segmenter release, mmsegmentation).

    Raises:
        FewshotError: as :func:`load_model` for a missing or unreadable checkpoint.
    """
    path = checkpoint_file(path)
    if path.suffix != ".safetensors":
        return None
    return document_scale(read_checkpoint_document(path), path)


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> Segmenter:
    """Load a Segmenter in eval mode from any supported checkpoint.

    Args:
        path: a ``.safetensors`` of this project, a run folder (its best checkpoint), an
            original release's ``checkpoint.pth`` (``variant.yml`` beside it) or its folder,
            or an mmsegmentation Segmenter ``.pth``.
        device: where to put the model.

    Returns:
        the model; ``model.ontology`` is the checkpoint's :class:`Ontology` where it names one,
        ``model.scale`` its :class:`CheckpointScale` (None where it records none).

    Raises:
        FewshotError: missing or unreadable file, unknown format, weights that do not fit.
    """
    path = checkpoint_file(path)
    if path.suffix == ".safetensors":
        model = _load_ours(path)
    elif path.suffix in (".pth", ".pt", ".bin"):
        variant = path.parent / "variant.yml"
        data = read_state_file(path)
        state = unwrap_state_dict(data)
        if is_mmseg_state_dict(state):
            model = load_mmseg(path, data, state)
        elif variant.is_file():
            model = load_original(path, variant, data)
        else:
            raise FewshotError(path, _unknown_layout(data, state))
    else:
        raise FewshotError(
            path, f"unknown checkpoint format (expected .safetensors or .pth; {SUPPORTED_LAYOUTS})"
        )
    return model.to(device).eval()


def _unknown_layout(data: dict[str, Any], state: dict[str, torch.Tensor]) -> str:
    """Why a readable .pth is no supported checkpoint, naming what it holds."""
    keys = sorted(state) or sorted(str(k) for k in data)
    shown = ", ".join(keys[:4]) + (", ..." if len(keys) > 4 else "")
    if not state:
        what = f"no tensors (top-level keys: {shown or 'none'})"
    elif any(k.startswith("backbone.") for k in state):
        what = f"backbone.* without decode_head.cls_emb: not Segmenter's mask head ({shown})"
    else:
        what = f"{len(state)} tensors ({shown}) and no variant.yml beside it"
    return f"unknown checkpoint layout: {what}; supported: {SUPPORTED_LAYOUTS}"
