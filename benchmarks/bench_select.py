"""Cost of `fewshot select` over a long log, against the bare model forward of its frames.

    python benchmarks/bench_select.py [--quick] [--frames N] [--model segmenter_vit_s16]
                                      [--bare-frames 200] [--device cpu|cuda]

The log (generated here: a drive with reverses, textured camera frames as JPEG) is ranked
end to end by :func:`fewshot_seg.select.selection.select_frames` with novelty against a small
dataset: reading and decoding every frame, one forward per frame, the signals, reverses from
the poses, k-center picks, then the pre-annotations, copies and preview of the picks. The
reference is the bare forward of the same model on pre-made, pre-normalised batches of the
same size, measured before and after in the same run (on up to --bare-frames frames each,
scaled to the log's length: a steady per-frame rate). Target: <= 1.2x.
Last line: JSON with ``ratio_vs_bare_forward``.

The default model is the tiny Segmenter: its forward (~15 ms a frame here) is the hardest
case for the fixed per-frame costs (decoding a JPEG is ~1 ms). ``--model segmenter_vit_s16``
runs the paper's model (~80 ms a frame at 320x240 on 2 CPU cores; 4 minutes for 1,000).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from fewshot_seg.core.devices import select_device
from fewshot_seg.core.geometry import CameraModel
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb
from fewshot_seg.formats.logs import LogCalibration, LogWriter
from fewshot_seg.model import build_model, save_checkpoint
from fewshot_seg.select.selection import SelectOptions, select_frames
from fewshot_seg.train import load_train_config

WIDTH, HEIGHT, RATE_HZ = 320, 240, 10.0


def textured(rng: np.random.Generator) -> np.ndarray:
    """A (HEIGHT, WIDTH, 3) uint8 image of smooth colour blobs plus grain (JPEG-realistic)."""
    coarse = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    image = cv2.resize(coarse, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    grain = rng.integers(-12, 13, image.shape)
    return np.clip(image.astype(np.int16) + grain, 0, 255).astype(np.uint8)


def write_log(root: Path, frames: int) -> Path:
    """A log of ``frames`` camera frames at 10 Hz; the vehicle backs up three times."""
    rng = np.random.default_rng(0)
    K = np.array([[200.0, 0, WIDTH / 2], [0, 200.0, HEIGHT / 2], [0, 0, 1]])
    camera = CameraModel("front", WIDTH, HEIGHT, K, np.zeros(5), np.eye(4))
    speed = np.full(frames, 2.0)
    for start in np.linspace(0.2, 0.8, 3) * frames:
        speed[int(start) : int(start) + 15] = -1.0
    x = np.r_[0.0, np.cumsum(speed[:-1] / RATE_HZ)]
    stamps = 1_700_000_000 * 10**9 + (np.arange(frames) * 1e9 / RATE_HZ).astype(np.int64)
    with LogWriter(root) as log:
        log.calibration = LogCalibration("offroad6", {"front": camera}, {"top": np.eye(4)})
        log.write_scan("top", int(stamps[0]), np.zeros((1, 4), np.float32))
        for stamp, position in zip(stamps, x, strict=True):
            log.add_pose(int(stamp), [position, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            ok, data = cv2.imencode(".jpg", textured(rng)[:, :, ::-1])
            log.write_image_bytes("front", int(stamp), data.tobytes(), suffix=".jpg")
    return root


def write_dataset(root: Path, count: int) -> Path:
    """``count`` labelled images: the training set novelty compares frames with."""
    rng = np.random.default_rng(1)
    with DatasetWriter(root, DatasetInfo(name="seen", ontology="offroad6")) as writer:
        for i in range(count):
            sid = f"s{i:04d}"
            rel = writer.image_relpath(sid, ".jpg")
            write_rgb(writer.root / rel, textured(rng))
            label = np.zeros((HEIGHT, WIDTH), np.uint8)
            writer.add(id=sid, image=rel, label=writer.write_label(sid, label), split="train")
    return root


def premade_batch(log: Path, model, batch: int, device: torch.device) -> torch.Tensor:
    """The log's first ``batch`` frames, decoded and normalised once.

    The bare forward's input (real images: random noise runs the same model measurably slower).
    """
    from fewshot_seg.formats.images import read_rgb

    frames = sorted((log / "camera" / "front").glob("*.jpg"))[:batch]
    images = torch.stack([torch.from_numpy(read_rgb(p)).permute(2, 0, 1) for p in frames])
    mean = torch.tensor(model.config.mean).view(1, 3, 1, 1)
    std = torch.tensor(model.config.std).view(1, 3, 1, 1)
    return ((images.float() / 255 - mean) / std).to(device)


def bare_forward(model, x: torch.Tensor, frames: int, device: torch.device) -> float:
    """Seconds for the bare forward of ``frames`` frames, ``len(x)`` per pass, on ``x``."""
    batch = len(x)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    with torch.inference_mode():
        model(x)
        sync()
        started = time.perf_counter()
        for _ in range(int(np.ceil(frames / batch))):
            model(x)
        sync()
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="300 frames instead of 1,000")
    parser.add_argument("--frames", type=int, default=0)
    parser.add_argument("--model", default="segmenter_tiny", help="a configs/models/ name")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--bare-frames", type=int, default=400, help="frames per bare timing")
    args = parser.parse_args()
    frames = args.frames or (300 if args.quick else 1000)
    device = select_device(args.device)
    ontology = load_ontology("offroad6")
    config = load_train_config("tiny", [f"model={args.model}", "model.pretrained=false"])
    torch.manual_seed(0)
    model = build_model(config.segmenter_config(ontology.num_classes)).to(device).eval()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        log = write_log(root / "log", frames)
        seen = write_dataset(root / "seen", 50)
        model.ontology = ontology
        checkpoint = save_checkpoint(model, root / "model.safetensors", ontology=ontology)
        options = SelectOptions(
            budget=20, min_gap_s=2.0, against=(seen,), batch=args.batch, device=str(device)
        )
        # Warm-up on a short log of its own: kernels chosen, allocator and caches primed.
        select_frames(write_log(root / "warm_log", 24), checkpoint, root / "warm", options=options)
        x = premade_batch(log, model, args.batch, device)
        bare_frames = min(frames, args.bare_frames)
        before = bare_forward(model, x, bare_frames, device) * frames / bare_frames
        started = time.perf_counter()
        selection = select_frames(log, checkpoint, root / "out", options=options)
        total = time.perf_counter() - started
        after = bare_forward(model, x, bare_frames, device) * frames / bare_frames
    bare = (before + after) / 2
    result = {
        "name": "select",
        "model": args.model,
        "frames": frames,
        "size": [WIDTH, HEIGHT],
        "batch": args.batch,
        "budget": 20,
        "picked": len(selection),
        "against_images": 50,
        "device": str(device),
        "select_s": round(total, 3),
        "bare_forward_s": round(bare, 3),
        "frames_per_s": round(frames / total, 2),
        "ratio_vs_bare_forward": round(total / bare, 3),
    }
    print(
        f"select: {frames} frames in {total:.2f} s ({frames / total:.1f} frames/s); bare forward"
        f" {bare:.2f} s; ratio {total / bare:.3f}"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
