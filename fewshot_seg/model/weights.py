"""Weights for Segmenter: pretrained encoders, reading weight files, fitting a state dict.

- Pretrained encoders come from timm (the model hub, where a network exists, or its local
  Hugging Face cache) or a local file: Google's JAX ``.npz`` (read by timm's public
  ``VisionTransformer.load_pretrained``), ``.safetensors`` or a ``.pth`` state dict (timm,
  ``encoder.`` / ``backbone.`` prefixed, or an mmseg checkpoint's backbone).
- Whole checkpoints of other releases are imported by one module per origin:
  :mod:`fewshot_seg.model.import_original` and :mod:`fewshot_seg.model.import_mmseg`.

Every ``.pth`` is read by :func:`fewshot_seg.model.pth.read_pth`: torch's restricted
unpickler, never an arbitrary unpickle.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.model.mmseg_keys import convert_mmseg_state_dict, is_mmseg_state_dict
from fewshot_seg.model.pth import read_pth
from fewshot_seg.model.segmenter import Segmenter

SUPPORTED_LAYOUTS = (
    "this project's .safetensors, an original Segmenter checkpoint.pth with variant.yml, "
    "an mmsegmentation Segmenter .pth (plain or the Runner's iter_N.pth)"
)
"""The checkpoint layouts :func:`fewshot_seg.model.load_model` reads, for error messages."""

WEIGHT_SUFFIXES = (".npz", ".safetensors", ".pth", ".pt", ".bin")


# ----------------------------------------------------------------------------- reading files


def read_state_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``.safetensors`` or ``.pth`` file into a dict (no pickled code is run)."""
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
    return read_pth(path, SUPPORTED_LAYOUTS)


def unwrap_state_dict(data: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The state dict inside the usual wrappers (``model``, ``state_dict``, ``module``)."""
    for key in ("model", "state_dict", "module"):
        inner = data.get(key)
        if isinstance(inner, dict) and any(isinstance(v, torch.Tensor) for v in inner.values()):
            data = inner
            break
    state = {k: v for k, v in data.items() if isinstance(v, torch.Tensor)}
    return {k.removeprefix("module."): v for k, v in state.items()}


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


# ``pretrained`` is the model config's value (false, true or a path), not a flag.
def load_pretrained_encoder(model: Segmenter, pretrained: bool | str | os.PathLike[str]) -> None:  # noqa: FBT001
    """Put pretrained weights into ``model.encoder``.

    Args:
        model: a freshly built Segmenter.
        pretrained: False (keep the random initialisation), True (timm's weights for
            ``model.config.encoder``, downloaded by timm), or a path to a ``.npz`` (timm's
            JAX format), ``.safetensors`` or ``.pth`` file of a timm-named ViT state dict (a
            ``encoder.`` / ``backbone.`` prefix and mmseg names are accepted), or a
            downloaded Hugging Face model folder holding one (a snapshot or a cache
            repository ``models--timm--NAME``).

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
    if path.is_dir():
        path = _weights_in_folder(path)
    if not path.is_file():
        raise FewshotError(path, "no such pretrained weights file")
    if path.suffix == ".npz":
        _load_jax_npz(model, path)
        return
    if path.suffix not in WEIGHT_SUFFIXES:
        raise FewshotError(
            path, f"unknown weights format (use one of {', '.join(WEIGHT_SUFFIXES)})"
        )
    state = unwrap_state_dict(read_state_file(path))
    if is_mmseg_state_dict(state) or any(k.startswith("backbone.layers.") for k in state):
        state = {
            k.removeprefix("encoder."): v
            for k, v in convert_mmseg_state_dict(state, path).items()
            if k.startswith("encoder.")
        }
    else:
        for prefix in ("encoder.", "backbone."):
            if any(k.startswith(prefix) for k in state):
                state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
                break
    _load_encoder_state(model, state, path)


def _load_jax_npz(model: Segmenter, path: Path) -> None:
    """Google's JAX ``.npz`` layout (big_vision / the ViT release) into ``model.encoder``.

    timm's public ``VisionTransformer.load_pretrained`` reads it: it finds the layout's key
    prefix, transposes the JAX kernels to torch's, resizes the position embeddings
    (bilinear, no antialiasing) and the patch kernel to the encoder's grid, and skips the
    classifier head (the encoder has none). A key the encoder needs and the file lacks is
    an error. Encoders of other timm classes have no reader of this layout.
    """
    load = getattr(model.encoder, "load_pretrained", None)
    if load is None:
        raise FewshotError(
            path,
            f"a JAX .npz fits only a timm VisionTransformer encoder, not "
            f"{type(model.encoder).__name__} ({model.config.encoder}); use .safetensors or .pth",
        )
    try:
        load(str(path))
    except (KeyError, ValueError, RuntimeError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FewshotError(path, f"not a timm JAX ViT .npz: {first}") from None


def _load_encoder_state(model: Segmenter, state: dict[str, torch.Tensor], where: Any) -> None:
    from timm.models.vision_transformer import checkpoint_filter_fn

    state = {
        k: v for k, v in state.items() if not k.startswith(("head.", "head_dist.", "fc_norm."))
    }
    try:
        # timm's filter resizes position embeddings and patch kernels to this model's grid.
        # It is annotated for a VisionTransformer but reads only the attributes a timm ViT-like
        # encoder has (pos_embed, patch_embed, ...); the encoder is typed nn.Module.
        state = checkpoint_filter_fn(state, model.encoder)  # type: ignore[arg-type]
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


def _weights_in_folder(folder: Path) -> Path:
    """The weights file of a downloaded Hugging Face model folder.

    A snapshot (the files themselves) or a cache repository (``models--timm--NAME``:
    ``refs/main`` names the snapshot).
    """
    places = [folder]
    ref = folder / "refs" / "main"
    if ref.is_file():
        places.append(folder / "snapshots" / ref.read_text(encoding="utf-8").strip())
    places += sorted((folder / "snapshots").glob("*")) if (folder / "snapshots").is_dir() else []
    for place in places:
        for filename in _HUB_FILES:
            if (place / filename).is_file():
                return place / filename
    raise FewshotError(
        folder,
        f"no weights in this folder (looked for {', '.join(_HUB_FILES)}, also under "
        "snapshots/ of a Hugging Face cache repository)",
    )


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
    """A quick TCP check of the hub.

    So that an offline machine fails at once instead of after the hub client's minute of
    retries.
    """
    import socket

    try:
        with socket.create_connection((host, 443), timeout=timeout):
            return True
    except OSError:
        return False


def _load_from_timm(model: Segmenter) -> None:
    """Timm's pretrained weights for the encoder name.

    From the local Hugging Face cache when they are there, else downloaded by timm, else a
    FewshotError saying where to put them.
    """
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
