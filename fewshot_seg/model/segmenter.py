"""Segmenter: a timm ViT encoder and the mask transformer decoder (Strudel et al., ICCV 2021).

Faithful to the original release (rstrudel/segmenter) so that its checkpoints import with
identical logits (docs/formats.md, "Checkpoints"):

- inputs are zero-padded on the right / bottom to a multiple of the patch size, and the
  logits are cropped back afterwards;
- the encoder is any timm Vision Transformer; its position embeddings are resized bilinearly
  (``align_corners=False``, no antialiasing: :func:`resize_pos_embed`) when the patch grid
  differs from the one it was built for;
- the decoder projects the patch tokens (``proj_dec``), appends ``n_cls`` learned class
  embeddings after them, runs pre-norm transformer blocks and a LayerNorm, projects patches
  and classes with bias-free matrices (``proj_patch``, ``proj_classes``), L2-normalises both,
  takes their dot products as masks and normalises the masks over the class axis
  (``mask_norm``); the masks are upsampled bilinearly to the padded input size;
- every LayerNorm has eps 1e-5 (``torch.nn.LayerNorm``'s default, which the original uses;
  timm's ViTs default to 1e-6).

A checkpoint imported from mmsegmentation keeps mmseg's own rules instead (its
``SegmenterConfig.origin`` is ``mmseg``, see :data:`ORIGINS`): the masks of a padded input are
resized straight to the input size (mmseg's ``decode_head.predict``), and the position
embeddings are resized only when the token count differs from the training grid's (mmseg's
``VisionTransformer._pos_embeding``).

Weights (pretrained encoders, checkpoint import, saving) live in :mod:`fewshot_seg.model.weights`
and :mod:`fewshot_seg.model.io`; this module is the architecture only.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import field
from typing import TYPE_CHECKING, Annotated, Any, Literal, Protocol, cast

import pydantic
import torch
import torch.nn.functional as F
from torch import nn

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Float, Int, null_as, validate
from fewshot_seg.model.mask_transformer import MaskTransformer, layer_norm

if TYPE_CHECKING:
    from fewshot_seg.core.ontology import Ontology
    from fewshot_seg.model.scale import CheckpointScale

VIT_MEAN_STD = ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
"""Input normalisation of the ImageNet-21k (augreg) ViTs and of the original Segmenter."""

IMAGENET_MEAN_STD = ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))
"""Input normalisation of DeiT backbones (the original release's ``normalization: deit``)."""

ORIGINS = {
    "fewshot-seg": "trained by this project (the original release's inference rules)",
    "segmenter": "the original Segmenter release (rstrudel/segmenter)",
    "mmseg": "mmsegmentation's Segmenter (0.x or 1.x)",
}
"""Where a model's weights come from: it decides the rules its logits follow.

``fewshot-seg`` and ``segmenter`` pad the input to the patch size, upsample the masks to the
padded size and crop; ``mmseg`` resizes the masks straight to the input size and keeps the
position embeddings of a grid with as many tokens as the training grid."""


def _size_pair(value: Any) -> Any:
    """``512`` -> ``(512, 512)``: one number for a square, else (height, width)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return (value, value)
    if isinstance(value, list | tuple) and len(value) != 2:
        raise ValueError("needs (height, width)")
    return value


def _triple(value: Any) -> Any:
    if isinstance(value, list | tuple) and len(value) != 3:
        raise ValueError("needs three values")
    return value


def _known_origin(value: str) -> str:
    if value not in ORIGINS:
        raise ValueError(f"expected one of {', '.join(ORIGINS)}")
    return value


_Size = Annotated[tuple[Int, Int], pydantic.BeforeValidator(_size_pair)]
_Rgb = Annotated[tuple[Float, Float, Float], pydantic.BeforeValidator(_triple)]
_NonNegative = Annotated[Float, pydantic.Field(ge=0)]


# A pydantic dataclass, not a Schema: the importers build it by keyword and adjust it (mmseg's
# BGR mean / std), and callers copy it with dataclasses.replace.
@pydantic.dataclasses.dataclass(config=pydantic.ConfigDict(extra="forbid"))
class SegmenterConfig:
    """Everything needed to build a :class:`Segmenter` (the ``model:`` part of a checkpoint YAML).

    Attributes:
        encoder: a timm ViT name, e.g. ``vit_small_patch16_384.augreg_in21k_ft_in1k``.
        n_cls: number of output classes.
        image_size: (height, width) in pixels the position embeddings are built for.
        encoder_kwargs: overrides passed to ``timm.create_model`` (``embed_dim``, ``depth``,
            ``num_heads``, ``patch_size``, ``mlp_ratio``): a custom ViT without a timm name.
        dropout: encoder dropout after adding the position embeddings.
        drop_path_rate: encoder stochastic depth (linearly increasing over blocks).
        decoder_layers: mask transformer blocks (2 in the paper's model).
        decoder_heads: attention heads of the decoder; None = width / 64 as in the original.
        decoder_mlp_ratio: hidden width of the decoder MLPs relative to the width.
        decoder_dropout: dropout inside the decoder blocks (0.1 in the original).
        decoder_drop_path_rate: decoder stochastic depth.
        encoder_norm_eps, decoder_norm_eps: LayerNorm eps (1e-5 in the original; the
            mmsegmentation port uses 1e-6 in its encoder).
        pos_embed_interpolation: ``bilinear`` (original) or ``bicubic`` (mmsegmentation).
        mean, std: per-channel input normalisation of RGB in [0, 1].
        origin: a key of :data:`ORIGINS`: whose inference rules the logits follow.
        slide_window, slide_stride: (height, width) pixels of the checkpoint's own sliding-
            window inference (mmseg's ``test_cfg``): what ``--mode slide`` uses unless told
            otherwise; None: not stored.
        decoder_width: width of the decoder (mmseg's ``decode_head.embed_dims``); None: the
            encoder's width, as in the original.
    """

    encoder: str
    n_cls: Annotated[Int, pydantic.Field(ge=1)]
    image_size: _Size = (512, 512)
    encoder_kwargs: dict[str, Any] = field(default_factory=dict)
    dropout: _NonNegative = 0.0
    drop_path_rate: _NonNegative = 0.1
    decoder_layers: Annotated[Int, pydantic.Field(ge=0)] = 2
    decoder_heads: Annotated[Int, pydantic.Field(ge=1)] | None = None
    decoder_mlp_ratio: Annotated[Float, pydantic.Field(gt=0)] = 4.0
    decoder_dropout: _NonNegative = 0.1
    decoder_drop_path_rate: _NonNegative = 0.0
    encoder_norm_eps: Annotated[Float, pydantic.Field(gt=0)] = 1e-5
    decoder_norm_eps: Annotated[Float, pydantic.Field(gt=0)] = 1e-5
    pos_embed_interpolation: Literal["bilinear", "bicubic"] = "bilinear"
    mean: _Rgb = VIT_MEAN_STD[0]
    std: _Rgb = VIT_MEAN_STD[1]
    origin: Annotated[str, pydantic.AfterValidator(_known_origin)] = "fewshot-seg"
    slide_window: _Size | None = None
    slide_stride: _Size | None = None
    decoder_width: Annotated[Int, pydantic.Field(ge=1)] | None = None

    _no_kwargs = null_as(dict, "encoder_kwargs")

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML-ready values (tuples as lists)."""
        return pydantic.TypeAdapter(SegmenterConfig).dump_python(self, mode="json")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "model config") -> SegmenterConfig:
        """Build from a mapping (the ``model:`` part of a checkpoint YAML).

        Raises:
            FewshotError: at ``where``, naming the unknown keys or the bad key and value.
        """
        return validate(SegmenterConfig, data, where, kind="model")


def resize_pos_embed(
    grid_embed: torch.Tensor, old_grid: tuple[int, int], new_grid: tuple[int, int], *, mode: str
) -> torch.Tensor:
    """Resample grid position embeddings to another patch grid.

    timm's public :func:`timm.layers.resample_abs_pos_embed` with the peers' settings: the
    original release (``segm/model/utils.py``) and mmseg (``VisionTransformer.resize_pos_embed``)
    both call ``F.interpolate`` with ``align_corners=False`` and no antialiasing. timm's own
    default, ``antialias=True``, is not their rule: it low-pass filters a grid that shrinks, and
    its bicubic uses PIL's kernel (a = -0.5, not -0.75) even when the grid grows, so the
    checkpoints of both releases would give other logits. ``align_corners`` is left at
    ``F.interpolate``'s default (False), which timm 0.9 cannot be given explicitly.

    Args:
        grid_embed: (1, old_h * old_w, D) embeddings of the grid tokens (no prefix tokens).
        old_grid: (rows, columns) of patches of ``grid_embed``.
        new_grid: (rows, columns) of patches wanted.
        mode: ``bilinear`` (original Segmenter) or ``bicubic`` (mmsegmentation).

    Returns:
        (1, new_h * new_w, D), the input itself when the grids are equal; computed in float32
        and returned in the input's dtype.
    """
    from timm.layers import resample_abs_pos_embed

    if tuple(old_grid) == tuple(new_grid):
        return grid_embed
    return resample_abs_pos_embed(
        grid_embed,
        new_size=list(new_grid),
        old_size=list(old_grid),
        num_prefix_tokens=0,
        interpolation=mode,
        antialias=False,
    )


class _PatchEmbed(Protocol):
    """The parts of a timm ``PatchEmbed`` that :class:`Segmenter` reads."""

    patch_size: tuple[int, int]
    grid_size: tuple[int, int]
    proj: nn.Module
    norm: nn.Module


class _TimmViT(Protocol):
    """The attributes of a timm Vision Transformer that :class:`Segmenter` reads."""

    embed_dim: int
    patch_embed: _PatchEmbed
    pos_embed: torch.Tensor | None
    pos_drop: nn.Module
    norm_pre: nn.Module
    blocks: Iterable[nn.Module]
    norm: nn.Module


def _timm_vit(encoder: nn.Module) -> _TimmViT:
    # timm.create_model is typed as returning nn.Module, whose attributes mypy sees as
    # Tensor | Module; the encoder is the timm ViT that config.encoder names (Segmenter
    # checks for patch_embed and blocks), with the attributes _TimmViT lists.
    return cast(_TimmViT, encoder)


class Segmenter(nn.Module):
    """Segmenter = timm ViT encoder + :class:`MaskTransformer`.

    ``model(x)`` takes (B, 3, H, W) normalised float images of any H, W and returns logits
    (B, n_cls, H, W). Build one with :func:`build_model`.
    """

    def __init__(self, config: SegmenterConfig) -> None:
        import timm

        super().__init__()
        self.config = config
        try:
            self.encoder = timm.create_model(
                config.encoder,
                pretrained=False,
                num_classes=0,
                global_pool="",
                img_size=tuple(config.image_size),
                drop_rate=0.0,
                pos_drop_rate=config.dropout,
                drop_path_rate=config.drop_path_rate,
                norm_layer=layer_norm(config.encoder_norm_eps),
                **config.encoder_kwargs,
            )
        except (RuntimeError, TypeError, ValueError, AssertionError) as exc:
            raise FewshotError(
                config.encoder, f"cannot build this timm ViT encoder: {exc}"
            ) from None
        if not hasattr(self.encoder, "patch_embed") or not hasattr(self.encoder, "blocks"):
            raise FewshotError(config.encoder, "not a timm Vision Transformer")
        vit = _timm_vit(self.encoder)
        self.patch_size = tuple(vit.patch_embed.patch_size)
        rows, columns = vit.patch_embed.grid_size
        self.grid_size = (rows, columns)
        width = int(vit.embed_dim)
        decoder_width = config.decoder_width or width
        heads = config.decoder_heads or max(1, decoder_width // 64)
        self.decoder = MaskTransformer(
            n_cls=config.n_cls,
            d_encoder=width,
            d_model=decoder_width,
            n_layers=config.decoder_layers,
            n_heads=heads,
            mlp_ratio=config.decoder_mlp_ratio,
            dropout=config.decoder_dropout,
            drop_path_rate=config.decoder_drop_path_rate,
            norm_eps=config.decoder_norm_eps,
        )
        self.ontology: Ontology | None = None  # set by the loaders when the checkpoint names one
        # The sizes it was trained and validated at (model.scale.CheckpointScale), when known.
        self.scale: CheckpointScale | None = None

    @property
    def n_cls(self) -> int:
        """The number of output classes."""
        return self.config.n_cls

    def _prefix_tokens(self, batch: int) -> list[torch.Tensor]:
        # timm's order: class token, distillation token (DeiT), register tokens.
        vit = self.encoder
        tokens = []
        for name in ("cls_token", "dist_token", "reg_token"):
            token = getattr(vit, name, None)
            if token is not None:
                tokens.append(token.expand(batch, -1, -1))
        return tokens

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """Encoder patch tokens of a padded batch.

        Args:
            x: (B, 3, H, W) with H, W multiples of the patch size.

        Returns:
            tokens (B, gh * gw, D) without prefix tokens, and the grid (gh, gw).
        """
        vit = _timm_vit(self.encoder)
        grid = (x.shape[2] // self.patch_size[0], x.shape[3] // self.patch_size[1])
        tokens = vit.patch_embed.proj(x).flatten(2).transpose(1, 2)
        tokens = vit.patch_embed.norm(tokens)
        prefix = self._prefix_tokens(x.shape[0])
        n_prefix = int(getattr(vit, "num_prefix_tokens", len(prefix)))
        pos = vit.pos_embed
        if pos is not None:
            embedded_prefix = 0 if getattr(vit, "no_embed_class", False) else n_prefix
            pos_grid = pos[:, embedded_prefix:]
            # mmseg resizes only when the token count differs (a 2x8 grid of a 4x4 model
            # keeps the 4x4 embeddings, flattened): its checkpoints give its logits.
            same_count = grid[0] * grid[1] == pos_grid.shape[1]
            if not (self.config.origin == "mmseg" and same_count):
                pos_grid = resize_pos_embed(
                    pos_grid, self.grid_size, grid, mode=self.config.pos_embed_interpolation
                )
            if embedded_prefix:
                tokens = torch.cat(prefix + [tokens], dim=1)
                tokens = tokens + torch.cat((pos[:, :embedded_prefix], pos_grid), dim=1)
            else:
                tokens = torch.cat(prefix + [tokens + pos_grid], dim=1)
        else:
            tokens = torch.cat(prefix + [tokens], dim=1)
        tokens = vit.pos_drop(tokens)
        tokens = vit.norm_pre(tokens)
        for block in vit.blocks:
            tokens = block(tokens)
        tokens = vit.norm(tokens)
        return tokens[:, n_prefix:], grid

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits of a batch.

        Args:
            x: (B, 3, H, W) float images, normalised with ``config.mean`` / ``config.std``.

        Returns:
            (B, n_cls, H, W) logits.
        """
        return self._logits_and_tokens(x)[0]

    def forward_with_embedding(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and an image embedding from one pass.

        The embedding is the mean of the encoder's patch tokens (after its final norm): what
        the decoder sees, so images the model finds alike lie close (``fewshot select`` ranks
        frames unlike the training images by it).

        Args:
            x: (B, 3, H, W) float images, normalised with ``config.mean`` / ``config.std``.

        Returns:
            (B, n_cls, H, W) logits and (B, D) float embeddings.
        """
        logits, tokens = self._logits_and_tokens(x)
        return logits, tokens.mean(dim=1)

    def forward_for_selection(
        self, x: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Logits, the image embedding and BADGE's gradient embedding from one pass.

        Args:
            x: (B, 3, H, W) float images, normalised with ``config.mean`` / ``config.std``.

        Returns:
            (B, n_cls, H, W) logits, (B, D) embeddings (:meth:`forward_with_embedding`) and
            (B, n_cls * d_model) gradient embeddings (:meth:`MaskTransformer.class_gradients`).
        """
        size = (x.shape[2], x.shape[3])
        x = self._pad_to_patch(x)
        tokens, grid = self.encode(x)
        feats, classes = self.decoder.features(tokens)
        masks = self.decoder.masks(feats, classes, grid)
        logits = self.upsample_masks(masks, (x.shape[2], x.shape[3]), size)
        return logits, tokens.mean(dim=1), self.decoder.class_gradients(feats, classes, grid)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """The (B, D) embedding of :meth:`forward_with_embedding`, from the encoder alone."""
        return self.encode(self._pad_to_patch(x))[0].mean(dim=1)

    def _pad_to_patch(self, x: torch.Tensor) -> torch.Tensor:
        """Zero-pad the bottom and right of (B, 3, H, W) to multiples of the patch size."""
        pad_h = (-x.shape[2]) % self.patch_size[0]
        pad_w = (-x.shape[3]) % self.patch_size[1]
        return F.pad(x, (0, pad_w, 0, pad_h), value=0.0) if pad_h or pad_w else x

    def upsample_masks(
        self, masks: torch.Tensor, padded: tuple[int, int], size: tuple[int, int]
    ) -> torch.Tensor:
        """Patch-grid masks -> pixel logits, by the rule of the checkpoint's origin.

        Args:
            masks: (B, n_cls, gh, gw) decoder output for an input padded to ``padded``.
            padded: (height, width) of the padded input, multiples of the patch size.
            size: (height, width) of the input before padding.

        Returns:
            (B, n_cls, *size): bilinear (``align_corners=False``) to the padded size then
            cropped (original release, this project), or straight to ``size`` (mmseg).
        """
        if self.config.origin == "mmseg":
            return F.interpolate(masks, size=size, mode="bilinear", align_corners=False)
        masks = F.interpolate(masks, size=padded, mode="bilinear", align_corners=False)
        return masks[:, :, : size[0], : size[1]]

    def _logits_and_tokens(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and patch tokens of one forward pass.

        Returns:
            (B, n_cls, H, W) logits at the input size, and the (B, N, D) patch tokens of
            the padded input.
        """
        size = (x.shape[2], x.shape[3])
        x = self._pad_to_patch(x)
        tokens, grid = self.encode(x)
        masks = self.upsample_masks(self.decoder(tokens, grid), (x.shape[2], x.shape[3]), size)
        return masks, tokens


def build_model(config: SegmenterConfig | dict[str, Any]) -> Segmenter:
    """Build a randomly initialised :class:`Segmenter` (no pretrained weights loaded)."""
    if isinstance(config, dict):
        config = SegmenterConfig.from_dict(config)
    return Segmenter(config)
