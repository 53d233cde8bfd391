"""Seeded random streams and smooth noise fields for the synthetic world.

Every random choice of the generator draws from a stream named by ``(seed, purpose, index)``,
so one part (a camera frame, a LiDAR scan) does not shift the numbers of any other: adding a
frame to a drive leaves every other frame bit-identical.
"""

from __future__ import annotations

import zlib

import cv2
import numpy as np


def stream(seed: int, purpose: str, index: int = 0) -> np.random.Generator:
    """A numpy generator for one purpose, independent of every other purpose and index."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(purpose.encode()), index])


def fractal_noise(
    rng: np.random.Generator, shape: tuple[int, int], *, cell: float, octaves: int = 4
) -> np.ndarray:
    """Smooth value noise on a grid (fractal sum of bicubically upsampled random lattices).

    Args:
        rng: the random stream.
        shape: (rows, cols) of the output grid.
        cell: feature size of the coarsest octave, in grid cells.
        octaves: number of octaves; each halves the feature size and the amplitude.

    Returns:
        (rows, cols) float32, roughly zero-mean with standard deviation about 1.
    """
    rows, cols = shape
    out = np.zeros(shape, dtype=np.float32)
    amplitude, total = 1.0, 0.0
    size = float(cell)
    for _ in range(octaves):
        lr = max(2, int(np.ceil(rows / size)) + 2)
        lc = max(2, int(np.ceil(cols / size)) + 2)
        lattice = rng.standard_normal((lr, lc)).astype(np.float32)
        up = cv2.resize(lattice, (int(lc * size), int(lr * size)), interpolation=cv2.INTER_CUBIC)
        out += amplitude * up[:rows, :cols]
        total += amplitude**2
        amplitude *= 0.5
        size = max(1.0, size / 2)
    return out / np.float32(np.sqrt(total))


def solid_texture(points: np.ndarray, waves: np.ndarray) -> np.ndarray:
    """Cheap 3D texture: a mean of sinusoids along fixed directions (no lattice, no hashing).

    Args:
        points: (N, 3) world points (m), already multiplied by the texture's frequency.
        waves: (K, 4) rows (dx, dy, dz, phase): unit directions and phases; wave k has
            frequency 1.9^k cycles per (scaled) metre.

    Returns:
        (N,) float32 in about [-1, 1]; the same point always gets the same value, so the
        texture stays on the surface whatever the view.
    """
    k = (waves[:, :3] * 2 * np.pi * (1.9 ** np.arange(len(waves)))[:, None]).astype(np.float32)
    phase = waves[:, 3].astype(np.float32)
    return np.sin(points.astype(np.float32) @ k.T + phase).mean(axis=1) * np.float32(1.4)
