"""Remapping YCOR (1076 samples) against just decoding and re-encoding the same files.

The reference does the unavoidable I/O of a remap with the same process pool: decode every
labels.png, encode it again as PNG with the same encoder, copy every rgb.jpg. The remap adds
the lookup table, the unknown-value check, the image-header check, the manifest and the
atomic rename; the ratio remap / reference is the cost of all that (goal: <= 1.3).

A second measure times the label encoder itself (``encode_label_png``: zlib level 1, no row
filter) against libpng's own choice (the five filters tried on every row) on the same labels,
in this process, and compares their sizes: the reason labels are written unfiltered.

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
from fewshot_seg.formats.images import encode_label_png, write_label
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


def label_encoder(source: Path, count: int = 100) -> dict[str, float]:
    """Our label PNG encoder against libpng's all-filter default on ``count`` labels."""
    import cv2

    labels = []
    for path in sorted(source.glob("*/iid*/labels.png"))[:count]:
        with Image.open(path) as im:
            labels.append(np.asarray(im))
    all_filters = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        all_filters += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_ALL_FILTERS]
    ours_s, theirs_s, ours_bytes, theirs_bytes = [], [], 0, 0
    for label in labels:
        start = time.perf_counter()
        ours = encode_label_png(label)
        ours_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        ok, theirs = cv2.imencode(".png", label, all_filters)
        theirs_s.append(time.perf_counter() - start)
        ours_bytes, theirs_bytes = ours_bytes + len(ours), theirs_bytes + theirs.size
    return {
        "label_encode_ms": round(1e3 * statistics.median(ours_s), 2),
        "label_encode_all_filters_ms": round(1e3 * statistics.median(theirs_s), 2),
        "label_encode_ratio": round(sum(ours_s) / sum(theirs_s), 3),
        "label_bytes_ratio": round(ours_bytes / theirs_bytes, 3),
    }


def remap(source: Path, dst: Path, workers: int) -> tuple[float, int]:
    start = time.perf_counter()
    count = remap_dataset("yamaha", source, dst, options=RemapOptions(workers=workers))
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
        encoder = label_encoder(source)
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
        **encoder,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
