"""The guided filter of ``--refine guided`` against kornia's ``guided_blur``, in one run.

``fewshot_seg.evaluate.refine.guided_filter`` (OpenCV box filters, the 3x3 covariance
inverted in closed form, numpy) against ``kornia.filters.guided_blur`` (the same filter in
torch: box means by convolution, ``torch.linalg.solve``), on the same inputs: six class
probabilities and a colour guide at 160x120 (the demo's label size, radius 4) and 320x240
(radius 8), eps 1e-4, one thread for both (``cv2.setNumThreads(1)``,
``torch.set_num_threads(1)``). Reported: time ratio kornia / ours and the largest difference
of the outputs. kornia is in the ``bench`` extra (``make bench`` installs it); without it
the benchmark says so and reports only its own time.

    python benchmarks/bench_refine.py [--repeats 20]

Times are the fastest of ``--repeats``. The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from typing import Any

import cv2
import numpy as np
import torch
from bench_skimage import (
    fastest,  # the fastest of N calls (run as a script: benchmarks/ is on the path)
)

from fewshot_seg.evaluate.refine import guided_filter


def case(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W, 3) guide in 0..1 with edges and noise, (H, W, 6) probabilities blurred across."""
    rng = np.random.default_rng(seed)
    guide = np.zeros((height, width, 3), np.float32)
    guide[:, : width // 2] = (0.55, 0.45, 0.30)
    guide[:, width // 2 :] = (0.20, 0.40, 0.15)
    guide += rng.normal(0, 0.03, guide.shape).astype(np.float32)
    logits = rng.normal(0, 1, (height // 8, width // 8, 6)).astype(np.float32)
    logits = cv2.resize(logits, (width, height), interpolation=cv2.INTER_LINEAR)
    probs = np.exp(logits - logits.max(2, keepdims=True))
    return np.clip(guide, 0, 1), (probs / probs.sum(2, keepdims=True)).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    try:
        from kornia.filters import guided_blur
    except ImportError:
        guided_blur = None
        print("kornia is not installed (pip install -e '.[bench]'): timing ours only")
    results: dict[str, Any] = {"benchmark": "refine", "repeats": args.repeats}
    for (height, width), radius in (((120, 160), 4), ((240, 320), 8)):
        guide, probs = case(height, width)
        ours_s, ours = fastest(
            args.repeats, partial(guided_filter, radius=radius, eps=1e-4), guide, probs
        )
        row: dict[str, Any] = {"ours_ms": round(1000 * ours_s, 2)}
        if guided_blur is not None:
            g = torch.from_numpy(guide).permute(2, 0, 1)[None]
            p = torch.from_numpy(probs).permute(2, 0, 1)[None]
            side = 2 * radius + 1
            theirs_s, theirs = fastest(args.repeats, guided_blur, g, p, side, 1e-4)
            difference = np.abs(theirs[0].numpy().transpose(1, 2, 0) - ours).max()
            row |= {
                "kornia_ms": round(1000 * theirs_s, 2),
                "ratio_kornia_over_ours": round(theirs_s / ours_s, 2),
                "max_difference": float(difference),
            }
        results[f"{width}x{height}"] = row
        print(f"{width}x{height}, radius {radius}: {row}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
