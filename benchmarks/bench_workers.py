"""Starting a pool's workers in a command that has imported torch and timm.

What `fewshot` pools and data loaders do now (core.parallel.worker_context: workers forked from
a fork server that imported torch and timm once) against the spawn start method they used
before (each worker imports torch, timm, torchvision and torch._dynamo again). Each round
starts a pool of ``--workers`` processes, runs one trivial task in each and shuts the pool
down. The fork server is started once per command and imports torch and timm in the
background: its first round waits for that and is reported apart. The ratio is the median
round, spawn / fork server (goal >= 10).

    python benchmarks/bench_workers.py [--workers 2] [--rounds 3]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import timm  # noqa: E402, F401  (a command that has built a model)
import torch  # noqa: E402, F401

from fewshot_seg.core.parallel import process_pool, worker_context  # noqa: E402


def _pid(_: int) -> int:
    return os.getpid()


def _round(make_pool, workers: int) -> float:
    started = time.perf_counter()
    pool = make_pool(workers)
    try:
        assert len(list(pool.map(_pid, range(workers)))) == workers
    finally:
        pool.shutdown(wait=True)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    started = time.perf_counter()
    worker_context()  # the fork server's start, once per command
    server_s = time.perf_counter() - started
    spawn = multiprocessing.get_context("spawn")
    ours, spawned = [], []
    for _ in range(args.rounds):
        ours.append(_round(process_pool, args.workers))
        spawned.append(_round(lambda n: ProcessPoolExecutor(n, mp_context=spawn), args.workers))
    result = {
        "name": "workers",
        "workers": args.workers,
        "fork_server_start_s": round(server_s, 3),
        "fork_server_first_round_s": round(ours[0], 3),
        "fork_server_round_s": round(statistics.median(ours), 3),
        "spawn_round_s": round(statistics.median(spawned), 3),
        "ratio": round(statistics.median(spawned) / statistics.median(ours), 1),
        "goal": {"ratio": ">= 10"},
    }
    print(
        f"workers: a pool of {args.workers} in {result['fork_server_round_s']} s from the fork "
        f"server (its first round, with its imports: {result['fork_server_first_round_s']} s) vs "
        f"{result['spawn_round_s']} s spawned: {result['ratio']}x (goal >= 10)"
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
