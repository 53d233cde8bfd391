"""Benchmark.

`fewshot map --checkpoint` on a generated log of 3 cameras: the model segments the camera
images inside the map loop (the cameras of one scan time in one batch; half precision on
CUDA). Reports camera frames per second of the whole map (model included) and of the model's
forward alone on the same batches, for the tiny model and the paper's ViT-S/16 (random
weights: nothing is downloaded), and the real-time factor of the map.

    python benchmarks/bench_map_model.py [--models segmenter_tiny,segmenter_vit_s16]
        [--scans 6] [--image-size 480x300] [--device cpu]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fewshot_seg.core.configs import read_yaml_mapping, resolve_config  # noqa: E402
from fewshot_seg.core.ontology import load_ontology  # noqa: E402
from fewshot_seg.mapping.build_map import MapOptions, build_map  # noqa: E402
from fewshot_seg.mapping.semantics import forget_segmented  # noqa: E402
from fewshot_seg.model import build_model, save_checkpoint  # noqa: E402
from tests.support.world import write_synthetic_log  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="segmenter_tiny,segmenter_vit_s16")
    parser.add_argument("--scans", type=int, default=6, help="scan times (3 cameras each)")
    parser.add_argument("--image-size", default="480x300", help="camera WxH")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    width, height = (int(v) for v in args.image_size.split("x"))
    ontology = load_ontology("offroad6")
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_map_model_") as tmp:
        log = write_synthetic_log(
            Path(tmp) / "log",
            scans=args.scans,
            cameras=("front", "left", "right"),
            image_size=(width, height),
            semantics=False,
        )
        for name in args.models.split(","):
            config = read_yaml_mapping(resolve_config("models", name))
            config.pop("pretrained", None)
            config["n_cls"] = ontology.num_classes
            torch.manual_seed(0)
            model = build_model(config).eval()
            checkpoint = save_checkpoint(
                model, Path(tmp) / f"{name}.safetensors", ontology=ontology
            )
            options = MapOptions(checkpoint=checkpoint, device=args.device)
            build_map(log, Path(tmp) / f"warm_{name}", options)  # warm-up: kernels, threads
            forget_segmented()  # else the timed map reads the warm-up's frames back
            summary = build_map(log, Path(tmp) / f"map_{name}", options)
            batch = torch.zeros(3, 3, height, width)
            with torch.inference_mode():
                model(batch)
                start = time.perf_counter()
                for _ in range(args.scans):
                    model(batch)
                forward_s = time.perf_counter() - start
            results[name] = {
                "camera_frames": summary.camera_frames,
                "map_wall_s": round(summary.wall_s, 2),
                "map_frames_per_s": round(summary.camera_frames / summary.wall_s, 2),
                "forward_frames_per_s": round(3 * args.scans / forward_s, 2),
                "real_time_factor": round(summary.real_time_factor, 3),
            }
            print(
                f"{name}: {results[name]['map_frames_per_s']} camera frames/s in the map, "
                f"{results[name]['forward_frames_per_s']} frames/s forward alone "
                f"({width}x{height}, {args.device}, batches of 3)"
            )
    print(json.dumps({"name": "map_model", "device": args.device, "models": results}))


if __name__ == "__main__":
    main()
