"""Novelty: how unlike the labelled training images a frame looks to the model.

A frame's embedding is the mean of the encoder's patch tokens
(``Segmenter.forward_with_embedding``). Its novelty is the Euclidean distance to the nearest
embedding of the training images (``--against DATASET``), in units of the training images'
own spacing (the median distance from one training image to its nearest other one): about 1
for a frame like the training images, far more for a biome the model never saw.

Why Euclidean and not cosine: what sets a new biome apart is largely *how far* its
embedding moves from the training images, and a cosine discards exactly that length. On the
synthetic survey log (desert training set, forest segment), the centred cosine ranked the
forest frames below the desert ones (AUC 0.31-0.78 across models); the scaled Euclidean
distance separated them completely (AUC 1.0: forest ~19, desert ~1.1).
"""

from __future__ import annotations

import numpy as np
import torch

# cdist's matrix-product shortcut loses ~1e-3 to cancellation: an exact copy of a training
# image would not come out at distance 0. The direct form costs N x M x D, fine at these sizes.
_EXACT = "donot_use_mm_for_euclid_dist"


def nearest_distance(queries: np.ndarray, references: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Euclidean distance of each query to its nearest reference.

    Args:
        queries: (N, D) float embeddings.
        references: (M, D) float embeddings, M >= 1.
        chunk: queries per distance matrix (bounds memory at chunk x M floats).

    Returns:
        (N,) float32 distances, in the embeddings' units.
    """
    q = torch.as_tensor(np.asarray(queries, dtype=np.float32))
    r = torch.as_tensor(np.asarray(references, dtype=np.float32))
    out = torch.empty(len(q), dtype=torch.float32)
    for start in range(0, len(q), chunk):
        out[start : start + chunk] = (
            torch.cdist(q[start : start + chunk], r, compute_mode=_EXACT).min(dim=1).values
        )
    return out.numpy()


def spacing(embeddings: np.ndarray, chunk: int = 2048) -> float:
    """The median distance from each embedding to its nearest other one.

    That is the embeddings' unit of closeness. It falls back to the median distance to the mean
    when all points coincide pairwise or there is one point, and to 1 when even that is 0.
    """
    e = torch.as_tensor(np.asarray(embeddings, dtype=np.float32))
    if len(e) >= 2:
        nearest = torch.empty(len(e))
        for start in range(0, len(e), chunk):
            d = torch.cdist(e[start : start + chunk], e, compute_mode=_EXACT)
            rows = torch.arange(len(d))
            d[rows, rows + start] = torch.inf  # not itself
            nearest[start : start + chunk] = d.min(dim=1).values
        value = float(np.median(nearest.numpy()))  # numpy's: the mean of the middle two
        if value > 0:
            return value
    value = float(np.median(torch.linalg.norm(e - e.mean(dim=0), dim=1).numpy())) if len(e) else 0.0
    return value if value > 0 else 1.0


def novelty(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """(N,) float32 distance of each query to the nearest reference.

    Divided by the references' :func:`spacing`.
    """
    return nearest_distance(queries, references) / np.float32(spacing(references))
