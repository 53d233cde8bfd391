"""The `fewshot predict` pipeline against the bare model forward on the same images.

Pipeline: decode the JPEGs from disk, normalise, forward, softmax, the 0.5 rule, write the
class PNGs (``fewshot_seg.evaluate.predict.predict``, readers and writers in threads).
Reference: the same model's forward alone on the same images, already decoded and
normalised in memory. Overhead = pipeline / reference - 1 (goal: <= 10%).

The model is the paper's architecture (Segmenter ViT-S/16, random weights: nothing is
downloaded) unless --model names another config in configs/models.

Usage: python benchmarks/bench_predict.py [--images 6] [--size 1024x512] [--quick]
Images come from the real YCOR test folder in ../shared when present, else generated.
Last line: a JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.evaluate.inference import InferenceOptions
from fewshot_seg.evaluate.predict import PredictOptions, collect_images, predict_images
from fewshot_seg.formats.images import read_rgb, write_rgb
from fewshot_seg.model import build_model, load_model, save_checkpoint

REPO = Path(__file__).resolve().parents[1]
YCOR = REPO.parent / "shared" / "datasets" / "ycor" / "yamaha_v0" / "valid"


def make_images(folder: Path, count: int, size: tuple[int, int]) -> list[Path]:
    folder.mkdir(parents=True)
    sources = sorted(YCOR.glob("iid*/rgb.jpg"))[:count] if YCOR.is_dir() else []
    rng = np.random.default_rng(0)
    paths = []
    for i in range(count):
        if i < len(sources):
            rgb = cv2.resize(read_rgb(sources[i]), size, interpolation=cv2.INTER_AREA)
        else:
            rgb = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        path = folder / f"{i:03d}.jpg"
        write_rgb(path, rgb)
        paths.append(path)
    return paths


def bare_forward(model: torch.nn.Module, images: list[torch.Tensor], batch: int) -> float:
    start = time.perf_counter()
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            model(torch.stack(images[i : i + batch]))
    return time.perf_counter() - start


def pipeline(model: torch.nn.Module, folder: Path, out: Path, batch: int) -> float:
    """Everything ``fewshot predict`` does per image, from the file list to the PNGs."""
    options = PredictOptions(inference=InferenceOptions(batch=batch, device="cpu"), overwrite=True)
    start = time.perf_counter()
    predict_images(model, collect_images([folder]), out, options=options)
    return time.perf_counter() - start


def serial_extra(model: torch.nn.Module, paths: list[Path], out: Path) -> float:
    """Seconds per image of everything but the forward, run alone in this thread.

    Decode, prepare, normalise, softmax, the 0.5 rule and the PNG write: the work the
    pipeline adds to each forward, measured without the model competing for the cores.
    """
    from fewshot_seg.evaluate.inference import Predictor
    from fewshot_seg.evaluate.predict import class_map
    from fewshot_seg.formats.images import write_label

    predictor = Predictor(model, InferenceOptions(device="cpu"))
    out.mkdir(parents=True, exist_ok=True)
    with torch.inference_mode():
        logits = model(predictor._shift.new_zeros((1, 3, *read_rgb(paths[0]).shape[:2])))
    start = time.perf_counter()
    for i, path in enumerate(paths):
        image = predictor.prepare(read_rgb(path))[None]
        x = image.float() * predictor._scale + predictor._shift  # as Predictor.logits does
        probs = torch.softmax(logits + x[:, :1].mean(), dim=1)[0]
        write_label(out / f"{i}.png", class_map(probs, 0.5))
    return (time.perf_counter() - start) / len(paths)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=6)
    parser.add_argument("--size", default="1024x512", help="WxH of the images")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--model", default="segmenter_vit_s16")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="4 images of 512x256")
    args = parser.parse_args()
    if args.quick:
        args.images, args.size = 4, "512x256"
    width, height = (int(v) for v in args.size.split("x"))
    ontology = load_ontology("offroad6")
    config = read_yaml_mapping(resolve_config("models", args.model))
    config.pop("pretrained", None)
    config["n_cls"] = ontology.num_classes
    torch.manual_seed(0)
    model = build_model(config).eval()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        checkpoint = save_checkpoint(model, tmp / "model.safetensors", ontology=ontology)
        paths = make_images(tmp / "images", args.images, (width, height))
        mean = torch.tensor(model.config.mean).view(3, 1, 1)
        std = torch.tensor(model.config.std).view(3, 1, 1)
        tensors = [
            (torch.from_numpy(read_rgb(p)).permute(2, 0, 1).float() / 255 - mean) / std
            for p in paths
        ]
        # The checkpoint is loaded once, as a command does: its load time is reported apart
        # (it does not grow with the number of images).
        start = time.perf_counter()
        loaded = load_model(checkpoint)
        load_s = time.perf_counter() - start
        bare_forward(model, tensors[:1], 1)  # warm-up: allocator, kernels
        pipeline(loaded, tmp / "images", tmp / "out", args.batch)  # warm-up: thread pools
        pipe_times, bare_times = [], []
        for repeat in range(args.repeats):
            order = ["bare", "pipe"] if repeat % 2 == 0 else ["pipe", "bare"]
            for which in order:
                if which == "bare":
                    bare_times.append(bare_forward(model, tensors, args.batch))
                else:
                    pipe_times.append(pipeline(loaded, tmp / "images", tmp / "out", args.batch))
        extra = serial_extra(loaded, paths, tmp / "serial")
    # The fastest of the repeats: on a shared machine the other processes only ever add
    # time, so the minimum is the least disturbed measurement of each side.
    t_pipe, t_bare = min(pipe_times), min(bare_times)
    median_overhead = statistics.median(pipe_times) / statistics.median(bare_times) - 1.0
    overhead = t_pipe / t_bare - 1.0
    print(f"bare forward  {t_bare:.2f} s for {args.images} images of {width}x{height}")
    print(f"predict       {t_pipe:.2f} s  (overhead {100 * overhead:+.1f}%)")
    print(f"checkpoint load (once per command) {load_s:.2f} s")
    print(f"non-forward work alone: {1000 * extra:.1f} ms per image")
    print(
        json.dumps(
            {
                "name": "predict",
                "model": args.model,
                "images": args.images,
                "size": f"{width}x{height}",
                "images_per_s": round(args.images / t_pipe, 3),
                "bare_images_per_s": round(args.images / t_bare, 3),
                "overhead": round(overhead, 4),
                "ratio_pipeline_over_bare": round(t_pipe / t_bare, 4),
                "median_overhead": round(median_overhead, 4),
                "extra_s_per_image": round(extra, 4),
                "extra_over_forward": round(extra / (t_bare / args.images), 4),
                "checkpoint_load_s": round(load_s, 3),
                "threads": torch.get_num_threads(),
            }
        )
    )


if __name__ == "__main__":
    main()
