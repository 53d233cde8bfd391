"""Remapping YCOR (1076 samples) against just decoding and re-encoding the same files.

The reference does the unavoidable I/O of a remap with the same process pool: decode every
labels.png, encode it again as PNG with the same encoder, copy every rgb.jpg. The remap adds
the lookup table, the unknown-value check, the image-header check, the manifest and the
atomic rename; the ratio remap / reference is the cost of all that (goal: <= 1.3).

Usage: python benchmarks/bench_remap.py [--repeats 3] [--source DIR]
Without the real YCOR in ../shared, a generated source of the same shape is used.
Last line: a JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

# The test world and toy datasets are test support (tests/support/), not part of the wheel;
# a benchmark run as a script finds them from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


import numpy as np
from PIL import Image

from fewshot_seg.core.parallel import default_workers, process_pool
from fewshot_seg.formats.images import write_label
from fewshot_seg.labels.remap import RemapOptions, remap_dataset

REPO = Path(__file__).resolve().parents[1]
YCOR = REPO.parent / "shared" / "datasets" / "ycor" / "yamaha_v0"


def _reference_one(job: tuple[str, str, str]) -> None:
    label_path, image_path, out = job
    with Image.open(label_path) as im:
        values = np.asarray(im)
    write_label(Path(out) / "label.png", values)
    shutil.copyfile(image_path, Path(out) / "image.jpg")


def reference(source: Path, scratch: Path, workers: int) -> float:
    labels = sorted(source.glob("*/iid*/labels.png"))
    jobs = []
    for i, path in enumerate(labels):
        out = scratch / f"{i:06d}"
        out.mkdir(parents=True)
        jobs.append((str(path), str(path.parent / "rgb.jpg"), str(out)))
    start = time.perf_counter()
    with process_pool(workers) as pool:
        list(pool.map(_reference_one, jobs, chunksize=max(1, min(16, len(jobs) // (workers * 8)))))
    return time.perf_counter() - start


def remap(source: Path, dst: Path, workers: int) -> tuple[float, int]:
    start = time.perf_counter()
    count = remap_dataset("yamaha", source, dst, RemapOptions(workers=workers))
    return time.perf_counter() - start, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--source", type=Path, default=None)
    args = parser.parse_args()
    workers = default_workers()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source, data = args.source, "given"
        if source is None and YCOR.is_dir():
            source, data = YCOR, "ycor"
        elif source is None:
            from tests.support.toy import write_toy_yamaha

            source, data = write_toy_yamaha(tmp / "src", 931, 145, (1024, 544)), "generated"
        remap_times, reference_times = [], []
        count = 0
        for repeat in range(args.repeats):
            # Alternate the order so that neither side always runs on a warmer page cache.
            runs = [("ref", repeat), ("remap", repeat)]
            for kind, r in runs if repeat % 2 else runs[::-1]:
                if kind == "ref":
                    reference_times.append(reference(source, tmp / f"ref{r}", workers))
                else:
                    seconds, count = remap(source, tmp / f"out{r}", workers)
                    remap_times.append(seconds)
            shutil.rmtree(tmp / f"ref{repeat}")
            shutil.rmtree(tmp / f"out{repeat}")
    remap_s, reference_s = statistics.median(remap_times), statistics.median(reference_times)
    result = {
        "name": "remap",
        "data": data,
        "samples": count,
        "workers": workers,
        "remap_s": round(remap_s, 3),
        "reference_s": round(reference_s, 3),
        "samples_per_s": round(count / remap_s, 1),
        "ratio": round(remap_s / reference_s, 3),
        "goal_ratio_max": 1.3,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
