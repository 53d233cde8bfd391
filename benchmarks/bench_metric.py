"""Confusion accumulation of the paper's metric against torchmetrics' MulticlassJaccardIndex.

Both stream the same batches of softmax probabilities (B, C, H, W) with ignore pixels; at
threshold 0 the 0.5 rule reduces to plain argmax, so the per-class IoUs must be equal. The
ratio is torchmetrics' time over ours (> 1: ours is faster).

Usage: python benchmarks/bench_metric.py [--batches 8] [--batch 4] [--size 512x1024]
Last line: a JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.core.ontology import IGNORE_INDEX


def make_batches(count: int, batch: int, height: int, width: int, classes: int):
    generator = torch.Generator().manual_seed(0)
    batches = []
    for _ in range(count):
        probs = torch.softmax(
            torch.randn((batch, classes, height, width), generator=generator) * 2, 1
        )
        target = torch.randint(0, classes, (batch, height, width), generator=generator)
        target[torch.rand((batch, height, width), generator=generator) < 0.3] = IGNORE_INDEX
        batches.append((probs, target))
    return batches


def ours(batches, classes: int) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    matrix = ConfusionMatrix(classes, threshold=0.0)
    for probs, target in batches:
        matrix.update(probs, target)
    iou = matrix.iou()
    return time.perf_counter() - start, iou


def theirs(batches, classes: int) -> tuple[float, np.ndarray]:
    from torchmetrics.classification import MulticlassJaccardIndex

    start = time.perf_counter()
    metric = MulticlassJaccardIndex(num_classes=classes, ignore_index=IGNORE_INDEX, average="none")
    for probs, target in batches:
        metric.update(probs, target)
    iou = metric.compute().numpy() * 100.0
    return time.perf_counter() - start, iou


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--size", default="512x1024", help="HxW")
    parser.add_argument("--classes", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    height, width = (int(v) for v in args.size.split("x"))
    batches = make_batches(args.batches, args.batch, height, width, args.classes)
    ours_times, their_times = [], []
    for repeat in range(args.repeats):
        # Alternate the order so that neither side always runs on warmer caches.
        order = [ours, theirs] if repeat % 2 == 0 else [theirs, ours]
        for function in order:
            seconds, iou = function(batches, args.classes)
            (ours_times if function is ours else their_times).append(seconds)
            if function is ours:
                ours_iou = iou
            else:
                their_iou = iou
    max_diff = float(np.abs(ours_iou - their_iou).max())
    pixels = args.batches * args.batch * height * width
    t_ours, t_theirs = statistics.median(ours_times), statistics.median(their_times)
    print(f"ours        {t_ours:.3f} s  ({pixels / t_ours / 1e6:.1f} Mpx/s)")
    print(f"torchmetrics {t_theirs:.3f} s  ({pixels / t_theirs / 1e6:.1f} Mpx/s)")
    print(f"max |IoU difference| {max_diff:.2e} percentage points")
    print(
        json.dumps(
            {
                "name": "metric",
                "pixels": pixels,
                "ours_s": round(t_ours, 4),
                "torchmetrics_s": round(t_theirs, 4),
                "ratio_torchmetrics_over_ours": round(t_theirs / t_ours, 3),
                "max_abs_iou_diff": max_diff,
                "values_equal": max_diff < 1e-6,
                "threads": torch.get_num_threads(),
            }
        )
    )


if __name__ == "__main__":
    main()
