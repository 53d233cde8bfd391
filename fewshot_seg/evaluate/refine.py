"""Edge-aware refinement of a model's class probabilities: the guided filter.

Segmenter's mask transformer makes its masks on the patch grid (8 or 16 px) and upsamples
them bilinearly, so a class boundary in its output is a ramp a patch wide wherever it lies
in the image: a small rock comes out as a blob, a creek's edge as a blur. The guided filter
(He, Sun and Tang, "Guided Image Filtering", ECCV 2010 / TPAMI 2013) fits, in every window
of radius ``r``, each class's probability as a linear function of the image's colour, and
averages the fits: the ramps move onto the image's own edges. It is the refinement of
coarse segmentation outputs of Wu et al., "Fast End-to-End Trainable Guided Filter" (CVPR
2018), here applied after the softmax, without training. :func:`guided_filter` is the
colour-guided filter of the paper; its outputs are clipped at 0 and divided by their sum
over the classes, so they remain probabilities and the 0.5 rule applies as before.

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

import cv2
import numpy as np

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

    def apply(
        self, probabilities: torch.Tensor, guide: torch.Tensor, *, patch: int, input_width: int
    ) -> torch.Tensor:
        """:func:`refine_probabilities` with these settings, the window from :meth:`radius`.

        Args:
            probabilities: (B, C, H, W) float, at the size they are to be refined at.
            guide: (B, 3, H, W) uint8 RGB images at that size.
            patch: the model's patch size (pixels of its input).
            input_width: width of the image the model ran on (pixels).
        """
        radius = self.radius(patch, input_width, probabilities.shape[3])
        return refine_probabilities(probabilities, guide, radius=radius, eps=self.eps)


def refinement(name: str) -> GuidedRefinement | None:
    """The settings a ``--refine`` choice names (:data:`REFINE_CHOICES`; None for ``none``).

    Raises:
        ValueError: another name.
    """
    if name not in REFINE_CHOICES:
        raise ValueError(f"unknown refinement {name!r} (known: {', '.join(REFINE_CHOICES)})")
    return GuidedRefinement() if name == "guided" else None


def guided_filter(guide: np.ndarray, inputs: np.ndarray, *, radius: int, eps: float) -> np.ndarray:
    """He et al.'s guided filter with a colour guide (the paper's Algorithm 1, eq. 14-16).

    Args:
        guide: (H, W, 3) float32, the image's colours in 0..1.
        inputs: (H, W, C) float32, the channels to filter (here class probabilities).
        radius: window radius (pixels), 0 < radius < min(H, W).
        eps: regularisation (squared units of the guide).

    Returns:
        (H, W, C) float32.

    The window means are OpenCV box filters (running sums, reflected borders without the
    edge repeated: ``BORDER_REFLECT_101``), and the per-pixel 3x3 covariance is inverted
    in closed form (its adjugate over its determinant), all vectorised over the pixels
    and the channels: 10 ms for six 160x120 channels on one core, 2.5x kornia's
    ``guided_blur`` (same output to 4e-8), which the tests compare it with.
    """
    side = (2 * radius + 1, 2 * radius + 1)

    def box(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, -1, side, borderType=cv2.BORDER_REFLECT_101)

    channels = inputs.shape[2]
    red, green, blue = guide[..., 0], guide[..., 1], guide[..., 2]
    mean = box(guide)
    mr, mg, mb = mean[..., 0], mean[..., 1], mean[..., 2]
    products = box(np.stack([red * red, red * green, red * blue, green * green,
                             green * blue, blue * blue], -1))  # fmt: skip
    # The window's colour covariance plus eps on its diagonal, and its adjugate.
    s00 = products[..., 0] - mr * mr + eps
    s01 = products[..., 1] - mr * mg
    s02 = products[..., 2] - mr * mb
    s11 = products[..., 3] - mg * mg + eps
    s12 = products[..., 4] - mg * mb
    s22 = products[..., 5] - mb * mb + eps
    c00, c01, c02 = s11 * s22 - s12 * s12, s02 * s12 - s01 * s22, s01 * s12 - s02 * s11
    c11, c12, c22 = s00 * s22 - s02 * s02, s01 * s02 - s00 * s12, s00 * s11 - s01 * s01
    inverse_det = 1.0 / (s00 * c00 + s01 * c01 + s02 * c02)
    mean_p = box(inputs)
    cross = box(np.concatenate([inputs * red[..., None], inputs * green[..., None],
                                inputs * blue[..., None]], -1))  # fmt: skip
    v0 = cross[..., :channels] - mr[..., None] * mean_p
    v1 = cross[..., channels : 2 * channels] - mg[..., None] * mean_p
    v2 = cross[..., 2 * channels :] - mb[..., None] * mean_p

    def scaled(c: np.ndarray) -> np.ndarray:
        return (c * inverse_det)[..., None]

    # a = (Sigma + eps U)^-1 cov(I, p), b = mean(p) - a . mean(I), per window
    a0 = scaled(c00) * v0 + scaled(c01) * v1 + scaled(c02) * v2
    a1 = scaled(c01) * v0 + scaled(c11) * v1 + scaled(c12) * v2
    a2 = scaled(c02) * v0 + scaled(c12) * v1 + scaled(c22) * v2
    b = mean_p - a0 * mr[..., None] - a1 * mg[..., None] - a2 * mb[..., None]
    means = box(np.concatenate([a0, a1, a2, b], -1))
    return (
        means[..., :channels] * red[..., None]
        + means[..., channels : 2 * channels] * green[..., None]
        + means[..., 2 * channels : 3 * channels] * blue[..., None]
        + means[..., 3 * channels :]
    ).astype(np.float32, copy=False)


def refine_probabilities(
    probabilities: torch.Tensor, guide: torch.Tensor, *, radius: int, eps: float
) -> torch.Tensor:
    """The guided filter of each class's probability, clipped at 0 and renormalised.

    Args:
        probabilities: (B, C, H, W) float class probabilities (any device).
        guide: (B, 3, H, W) uint8 RGB images at the same size (any device).
        radius: window radius (pixels); the window is 2 x radius + 1 wide (at most the
            image's shorter side).
        eps: regularisation (squared units of the guide in 0..1).

    Returns:
        (B, C, H, W) float32 probabilities (each pixel's sum 1), on the probabilities'
        device. The filter runs on the CPU (:func:`guided_filter`).
    """
    import torch

    if guide.shape[0] != probabilities.shape[0] or guide.shape[2:] != probabilities.shape[2:]:
        raise ValueError(f"guide {tuple(guide.shape)} does not fit {tuple(probabilities.shape)}")
    # A window wider than the image is the whole image (reflected borders need radius < side).
    radius = min(radius, min(probabilities.shape[2:]) - 1)
    probs = probabilities.detach().float().cpu().numpy()
    if radius < 1:
        return torch.from_numpy(probs).to(probabilities.device)
    images = guide.detach().cpu().numpy()
    out = np.empty_like(probs)
    for i in range(len(probs)):
        colours = np.ascontiguousarray(images[i].transpose(1, 2, 0), dtype=np.float32) / 255.0
        given = np.ascontiguousarray(probs[i].transpose(1, 2, 0))
        filtered = guided_filter(colours, given, radius=radius, eps=eps)
        np.clip(filtered, 0.0, None, out=filtered)
        total = filtered.sum(axis=2, keepdims=True)
        # A pixel where every class was clipped to 0 (never seen on real outputs) keeps its input.
        refined = np.where(total > 1e-6, filtered / np.maximum(total, 1e-6), given)
        out[i] = refined.transpose(2, 0, 1)
    return torch.from_numpy(out).to(probabilities.device)
