"""Edge-aware refinement of a model's class probabilities: the guided filter.

Segmenter's mask transformer makes its masks on the patch grid (8 or 16 px) and upsamples
them bilinearly, so a class boundary in its output is a ramp a patch wide wherever it lies
in the image: a small rock comes out as a blob, a creek's edge as a blur. The guided filter
(He, Sun and Tang, "Guided Image Filtering", ECCV 2010 / TPAMI 2013) fits, in every window
of radius ``r``, each class's probability as a linear function of the image's colour, and
averages the fits: the ramps move onto the image's own edges. It is the refinement of
coarse segmentation outputs of Wu et al., "Fast End-to-End Trainable Guided Filter" (CVPR
2018), here applied after the softmax, without training. The filter is kornia's
``guided_blur`` (a colour guide, box means); its outputs are clipped at 0 and divided by
their sum over the classes, so they remain probabilities and the 0.5 rule applies as before.

Its two parameters: the window radius is one patch of the model's grid in the pixels the
probabilities are given at (``radius_patches`` x patch size x output / input width), the
width of the ramp it replaces; ``eps`` (squared units of the guide, colours in 0..1) is how
much colour variation counts as an edge: 1e-4, a standard deviation of 0.01 (2.5 grey
levels). Chosen on a world that is none of the demo's (seed 3) and checked on the demo's
three (docs/evaluation.md, "Refinement").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: the settings are read where torch is not (the CLI)
    import torch


#: ``--refine`` / ``eval.refine``: the model's own probabilities, or guided-filtered.
REFINE_CHOICES = ("none", "guided")


@dataclass(frozen=True)
class GuidedRefinement:
    """The guided filter's settings.

    Attributes:
        eps: regularisation, squared guide units (the image's colours in 0..1).
        radius_patches: window radius in patches of the model's grid.
    """

    eps: float = 1e-4
    radius_patches: float = 1.0

    def radius(self, patch: int, input_width: int, output_width: int) -> int:
        """Window radius (pixels of the output) for a model of ``patch`` px patches.

        Args:
            patch: the model's patch size (pixels of its input).
            input_width: width of the image the model ran on (pixels).
            output_width: width of the probabilities to refine (pixels).
        """
        return max(1, round(self.radius_patches * patch * output_width / input_width))


def refinement(name: str) -> GuidedRefinement | None:
    """The settings a ``--refine`` choice names (:data:`REFINE_CHOICES`; None for ``none``).

    Raises:
        ValueError: another name.
    """
    if name not in REFINE_CHOICES:
        raise ValueError(f"unknown refinement {name!r} (known: {', '.join(REFINE_CHOICES)})")
    return GuidedRefinement() if name == "guided" else None


def refine_probabilities(
    probabilities: torch.Tensor, guide: torch.Tensor, radius: int, eps: float
) -> torch.Tensor:
    """The guided filter of each class's probability, renormalised.

    Args:
        probabilities: (B, C, H, W) float class probabilities (any device).
        guide: (B, 3, H, W) uint8 RGB images at the same size, on the same device.
        radius: window radius (pixels); the window is 2 x radius + 1 wide (at most the
            image's shorter side).
        eps: regularisation (squared units of the guide in 0..1).

    Returns:
        (B, C, H, W) float32 probabilities (each pixel's sum 1), on the same device.
    """
    import torch
    from kornia.filters import guided_blur  # imported here: only refinement needs kornia

    if guide.shape[0] != probabilities.shape[0] or guide.shape[2:] != probabilities.shape[2:]:
        raise ValueError(f"guide {tuple(guide.shape)} does not fit {tuple(probabilities.shape)}")
    # A window wider than the image is the whole image (reflected borders need radius < side).
    radius = max(0, min(radius, min(probabilities.shape[2:]) - 1))
    side = 2 * radius + 1
    # reflect-101 borders: a window at the edge sees the image mirrored, not a padding colour.
    filtered = guided_blur(guide.float() / 255.0, probabilities.float(), side, eps)
    filtered = filtered.clamp_min(0.0)
    total = filtered.sum(dim=1, keepdim=True)
    # A pixel where every class was clipped to 0 (never seen on real outputs) keeps its input.
    return torch.where(total > 1e-6, filtered / total.clamp_min(1e-6), probabilities.float())
