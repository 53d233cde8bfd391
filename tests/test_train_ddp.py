"""Two CPU processes with the gloo backend: DDP keeps the ranks' weights equal and only
rank 0 writes the run folder."""

from __future__ import annotations

import os
import socket

import pandas as pd
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file
from test_train_data import make_color_dataset, one_torch_thread  # noqa: F401


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, data: str, run: str, out: str) -> None:
    os.environ.update(
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(1)
    import torch.distributed as dist

    from fewshot_seg.train import compose, load_train_config, train_run

    config = load_train_config("tiny", ["epochs=2", "workers=0", "model.decoder_dropout=0.1"])
    result = train_run(run, config, compose([data]))
    torch.save(result.state_dict, os.path.join(out, f"rank{rank}.pt"))
    dist.destroy_process_group()


def test_two_gloo_processes_agree(tmp_path):
    data = make_color_dataset(tmp_path / "toy", n=12, splits=("train", "train", "val"))
    run = tmp_path / "run"
    mp.spawn(
        _worker,
        args=(2, _free_port(), str(data), str(run), str(tmp_path)),
        nprocs=2,
        join=True,
    )
    states = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]
    assert states[0].keys() == states[1].keys()
    for key in states[0]:
        assert torch.allclose(states[0][key], states[1][key], atol=1e-6), key
    # Rank 0 wrote the run once: its checkpoint is the ranks' common weights.
    saved = load_file(run / "checkpoints" / "last.safetensors")
    assert all(torch.allclose(saved[k], states[0][k]) for k in saved)
    metrics = pd.read_csv(run / "metrics.csv")
    assert metrics["epoch"].tolist() == [1, 2]
    # 8 training images, batch 8 = 4 per process: one optimizer step per epoch.
    assert metrics["iterations"].tolist() == [1, 2]
    assert metrics["val_miou"].notna().all()
    # The weights moved away from their (seeded) initialisation: gradients were applied.
    from fewshot_seg.model.segmenter import Segmenter
    from fewshot_seg.train import load_train_config

    torch.manual_seed(0)
    initial = Segmenter(load_train_config("tiny").segmenter_config(6)).state_dict()
    assert not torch.equal(initial["decoder.cls_emb"], saved["decoder.cls_emb"])
