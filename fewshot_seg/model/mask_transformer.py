"""The Segmenter decoder, the mask transformer (Strudel et al., ICCV 2021).

The patch tokens are projected (``proj_dec``), ``n_cls`` learned class embeddings appended,
pre-norm transformer blocks and a LayerNorm run over both, patches and classes are projected
by bias-free matrices (``proj_patch``, ``proj_classes``) and L2-normalised, and their dot
products, normalised over the class axis (``mask_norm``), are the class masks. The parameter
names are the original release's, so its state dict loads without renaming
(:mod:`fewshot_seg.model.import_original`).
"""

from __future__ import annotations

from functools import partial

import torch
import torch.nn.functional as F
from torch import nn


def layer_norm(eps: float) -> partial[nn.LayerNorm]:
    """A LayerNorm factory with ``eps`` (the original uses torch's 1e-5, timm 1e-6)."""
    return partial(nn.LayerNorm, eps=eps)


def _init_weights(module: nn.Module) -> None:
    """The original decoder's initialisation: truncated normal linears, unit LayerNorms."""
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)


class MaskTransformer(nn.Module):
    """The Segmenter decoder: class embeddings attend jointly with the patch tokens.

    Parameter names follow the original release (``proj_dec``, ``cls_emb``, ``blocks``,
    ``decoder_norm``, ``proj_patch``, ``proj_classes``, ``mask_norm``) so its state dict
    loads without renaming.
    """

    def __init__(
        self,
        n_cls: int,
        d_encoder: int,
        d_model: int,
        n_layers: int,
        n_heads: int,
        mlp_ratio: float = 4.0,
        dropout: float = 0.1,
        drop_path_rate: float = 0.0,
        norm_eps: float = 1e-5,
    ) -> None:
        from timm.models.vision_transformer import Block

        super().__init__()
        self.n_cls = n_cls
        self.d_model = d_model
        drop_paths = torch.linspace(0, drop_path_rate, n_layers).tolist() if n_layers else []
        # timm's Block is the original's Block (pre-norm attention + GELU MLP, same names).
        self.blocks = nn.ModuleList(
            Block(
                d_model,
                n_heads,
                mlp_ratio=mlp_ratio,
                qkv_bias=True,
                proj_drop=dropout,
                attn_drop=dropout,
                drop_path=drop_paths[i],
                # timm annotates norm_layer as a class but only calls it (its own ViTs pass
                # a partial of LayerNorm too).
                norm_layer=layer_norm(norm_eps),  # type: ignore[arg-type]
            )
            for i in range(n_layers)
        )
        self.cls_emb = nn.Parameter(torch.randn(1, n_cls, d_model))
        self.proj_dec = nn.Linear(d_encoder, d_model)
        scale = d_model**-0.5
        # Plain matrices applied as ``x @ P`` (not nn.Linear, which would be ``x @ W.T``).
        self.proj_patch = nn.Parameter(scale * torch.randn(d_model, d_model))
        self.proj_classes = nn.Parameter(scale * torch.randn(d_model, d_model))
        self.decoder_norm = nn.LayerNorm(d_model, eps=norm_eps)
        self.mask_norm = nn.LayerNorm(n_cls, eps=norm_eps)
        self.apply(_init_weights)
        nn.init.trunc_normal_(self.cls_emb, std=0.02)

    def forward(self, patches: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        """Class masks on the patch grid.

        Args:
            patches: (B, gh * gw, d_encoder) encoder patch tokens (prefix tokens removed).
            grid: (gh, gw) patch grid.

        Returns:
            (B, n_cls, gh, gw) mask logits (after mask_norm).
        """
        return self.masks(*self.features(patches), grid)

    def features(self, patches: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The unit-norm patch features and class embeddings whose products are the masks.

        Args:
            patches: (B, N, d_encoder) encoder patch tokens.

        Returns:
            (B, N, d_model) patch features and (B, n_cls, d_model) class embeddings, each
            row of unit length.
        """
        x = self.proj_dec(patches)
        x = torch.cat((x, self.cls_emb.expand(x.shape[0], -1, -1)), dim=1)
        for block in self.blocks:
            x = block(x)
        x = self.decoder_norm(x)
        feats, classes = x[:, : -self.n_cls], x[:, -self.n_cls :]
        feats = feats @ self.proj_patch
        classes = classes @ self.proj_classes
        feats = feats / feats.norm(dim=-1, keepdim=True)
        classes = classes / classes.norm(dim=-1, keepdim=True)
        return feats, classes

    def masks(
        self, feats: torch.Tensor, classes: torch.Tensor, grid: tuple[int, int]
    ) -> torch.Tensor:
        """(B, n_cls, gh, gw) mask logits from :meth:`features` (the decoder's last layer)."""
        masks = self.mask_norm(feats @ classes.transpose(1, 2))  # (B, gh*gw, n_cls)
        return masks.transpose(1, 2).reshape(feats.shape[0], self.n_cls, grid[0], grid[1])

    def class_gradients(
        self, feats: torch.Tensor, classes: torch.Tensor, grid: tuple[int, int]
    ) -> torch.Tensor:
        """BADGE's gradient embedding of each image, for the decoder's last layer.

        The gradient of the image's mean cross-entropy against its own predicted classes
        (the argmax of each patch: BADGE's "hypothetical labels", Ash et al., ICLR 2020) with
        respect to its class embeddings, which act as the weights of the last layer (the masks
        are their products with the patch features). Its norm grows with the model's
        uncertainty and its direction says which classes and features are in doubt.

        Args:
            feats: (B, N, d_model) patch features of :meth:`features` (any autograd mode:
                they are copied).
            classes: (B, n_cls, d_model) class embeddings of :meth:`features`.
            grid: (gh, gw) patch grid.

        Returns:
            (B, n_cls * d_model) float32 gradient embeddings.
        """
        with torch.inference_mode(False), torch.enable_grad():
            f = feats.detach().float().clone()
            c = classes.detach().float().clone().requires_grad_(True)
            masks = self.masks(f, c, grid)
            loss = F.cross_entropy(masks, masks.argmax(dim=1), reduction="none")
            # Each image's loss depends on its own class embeddings only: one backward
            # pass gives every image's gradient.
            (grad,) = torch.autograd.grad(loss.mean(dim=(1, 2)).sum(), c)
        return grad.flatten(1)
