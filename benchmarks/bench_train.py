"""Training throughput.

The full step (reading, augmentation, batching, normalisation, forward, backward, SGD) against a
bare forward + backward + SGD step of the same model on a pre-made batch, in the same run. The
ratio says how much of the step the data pipeline costs (target >= 0.90). The loader runs as
training configures it (``workers: auto``: on a CPU whose cores the step's threads use, that is
loading in the training process); without --quick, 2 DataLoader workers are measured as well.

The full epoch and the bare steps alternate, one round each at a time; the reported ratio is
the median over rounds of full / bare, so that the load of other processes, which comes and
goes on a shared machine, affects both sides of each ratio alike.

    python benchmarks/bench_train.py [--quick] [--device cpu|cuda]

Without --quick it also times one ViT-S/16 (the paper's model) step at 512x512.
Last line: JSON with ``images_per_s`` and ``ratio_vs_bare_step``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fewshot_seg.core.devices import select_device
from fewshot_seg.core.ontology import load_ontology
from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb
from fewshot_seg.formats.run_folder import RunFolder
from fewshot_seg.train import compose, load_train_config
from fewshot_seg.train.data import normalise_batch, pad_collate
from fewshot_seg.train.loop import Distributed, Trainer
from fewshot_seg.train.loss import weighted_cross_entropy


def write_dataset(root: Path, n: int, size: int) -> Path:
    """Colour-coded toy images (each class its own colour) with dense labels, as JPEG."""
    colors = load_ontology("offroad6").colors
    rng = np.random.default_rng(0)
    with DatasetWriter(root, DatasetInfo(name="bench", ontology="offroad6")) as writer:
        for i in range(n):
            label = np.zeros((size, size), dtype=np.uint8)
            for c in rng.choice(6, size=3, replace=False):
                y, x = rng.integers(0, size // 2, 2)
                label[y : y + size // 2, x : x + size // 2] = c
            image = np.clip(colors[label] + rng.integers(-20, 21, (size, size, 3)), 0, 255)
            sid = f"b{i:04d}"
            rel = writer.image_relpath(sid, ".jpg")
            write_rgb(writer.root / rel, image.astype(np.uint8))
            writer.add(id=sid, image=rel, label=writer.write_label(sid, label), split="train")
    return root


@dataclass
class Measured:
    """Images/s per round of the full epoch and of as many bare steps, and of the loader."""

    full: list[float]
    bare: list[float]
    data_only: float
    workers: int

    @property
    def ratio(self) -> float:
        """Median over rounds of full / bare (each pair measured back to back)."""
        return statistics.median(f / b for f, b in zip(self.full, self.bare, strict=True))


def measure(
    config_name: str, overrides: list[str], n: int, size: int, device: str, rounds: int
) -> Measured:
    """Full and bare images/s of one config on a generated dataset.

    ``rounds`` times each in alternation (one epoch of the full loop, then as many bare steps).
    """
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "data", n, size)
        config = load_train_config(config_name, overrides)
        dev = select_device(device)
        trainer = Trainer(
            config,
            compose([data]),
            RunFolder(Path(tmp) / "run"),
            Distributed(),
            dev,
            resume=False,
            progress=None,
        )
        loader = trainer.loader()
        sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

        # The bare step: the same model and optimizer on one pre-made, pre-normalised batch.
        raw, labels, sizes = pad_collate(
            [trainer.train_set[(0, i)] for i in range(trainer.micro_batch)]
        )
        x = normalise_batch(
            raw.to(dev), sizes, mean=trainer.model.config.mean, std=trainer.model.config.std
        )
        y = labels.to(dev).long()
        model, optimizer = trainer.model, trainer.optimizer
        images = len(trainer.sampler)
        steps = max(1, images // trainer.micro_batch)

        def bare_step() -> None:
            with torch.autocast(
                dev.type, dtype=trainer.amp_dtype, enabled=trainer.amp_dtype is not None
            ):
                logits = model(x)
            loss = weighted_cross_entropy(logits, y, trainer.weights)
            trainer.scaler.scale(loss).backward()
            trainer.scaler.step(optimizer)
            trainer.scaler.update()
            optimizer.zero_grad(set_to_none=True)

        trainer.train_epoch(loader, 0)  # warm-up: workers start, kernels are chosen
        bare_step()
        # The data pipeline alone, on its own loader: what it can deliver per second.
        data_loader = trainer.loader()
        for _ in data_loader:  # start its workers
            pass
        started = time.perf_counter()
        for _ in data_loader:
            pass
        data_only = images / (time.perf_counter() - started)
        del data_loader
        full, bare = [], []
        for epoch in range(1, 1 + rounds):
            sync()
            started = time.perf_counter()
            trainer.train_epoch(loader, epoch)
            sync()
            full.append(images / (time.perf_counter() - started))
            model.train()
            started = time.perf_counter()
            for _ in range(steps):
                bare_step()
            sync()
            bare.append(steps * trainer.micro_batch / (time.perf_counter() - started))
        return Measured(full, bare, data_only, trainer.workers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny model only, about a minute")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    # Crops of 192 px: small enough for a quick CPU run, large enough that the model, not
    # per-sample Python overhead, sets the step time (as with the paper's 512 px crops).
    size, crop = 240, 192
    overrides = [
        "epochs=100",  # the schedule's length; the benchmark runs a few epochs of it
        "batch_size=8",
        f"augment.scale=[{size},{size}]",
        "augment.ratio_range=[0.75,1.25]",
        f"augment.crop=[{crop},{crop}]",
        "augment.crop_prob=1.0",
        f"device={args.device}",
    ]
    n = 32 if args.quick else 128
    rounds = 15 if args.quick else 8
    tiny = measure("tiny", overrides + ["workers=auto"], n, size, args.device, rounds)
    result = {
        "name": "train",
        "model": "segmenter_tiny",
        "crop": crop,
        "batch": 8,
        "workers": tiny.workers,
        "torch_threads": torch.get_num_threads(),
        "device": str(select_device(args.device)),
        "rounds": rounds,
        "images_per_s": round(statistics.median(tiny.full), 2),
        "bare_images_per_s": round(statistics.median(tiny.bare), 2),
        "data_pipeline_images_per_s": round(tiny.data_only, 2),
        "ratio_vs_bare_step": round(tiny.ratio, 3),
        "ratio_best_vs_best": round(max(tiny.full) / max(tiny.bare), 3),
    }
    print(
        f"tiny, {tiny.workers} workers: full step {result['images_per_s']} img/s, bare step"
        f" {result['bare_images_per_s']} img/s, ratio {tiny.ratio:.3f}"
        f" (data pipeline alone {tiny.data_only:.1f} img/s)"
    )
    if not args.quick:
        two = measure("tiny", overrides + ["workers=2"], n, size, args.device, rounds)
        result["ratio_vs_bare_step_2_workers"] = round(two.ratio, 3)
        print(f"tiny, 2 workers: ratio {two.ratio:.3f}")
        vit = [
            "batch_size=2",
            "workers=auto",
            "augment.scale=[640,640]",
            "augment.ratio_range=[0.9,1.1]",
            "augment.crop=[512,512]",
            "augment.crop_prob=1.0",
            "model.pretrained=false",
            f"device={args.device}",
        ]
        big = measure("paper", vit, 4, 600, args.device, rounds=1)
        result["vit_s16_512_images_per_s"] = round(big.full[0], 3)
        result["vit_s16_512_bare_images_per_s"] = round(big.bare[0], 3)
        print(f"ViT-S/16 512x512: full {big.full[0]:.2f} img/s, bare {big.bare[0]:.2f} img/s")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
