"""`fewshot train`.

The tiny model learns, sparse labels train, the run folder, exact resume (epoch cap and
SIGKILL), config overrides and bad input.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import REPO, assert_one_line_error
from safetensors.torch import load_file

from fewshot_seg.core.metric import ConfusionMatrix
from fewshot_seg.formats.dataset import read_dataset
from fewshot_seg.formats.images import read_label
from fewshot_seg.model import load_model
from fewshot_seg.train import compose, load_train_config, train_run
from tests.support.datasets import make_color_dataset
from tests.support.fewshot_process import start_fewshot

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Dropout and drop-path on: resume must also restore the RNG streams they draw from.
STOCHASTIC = ["model.decoder_dropout=0.1", "model.drop_path_rate=0.1", "workers=0"]


def constant_predictor_miou(dataset_root, split: str = "val") -> float:
    """MIoU (no threshold) of predicting the most frequent training class everywhere."""
    dataset = read_dataset(dataset_root)
    counts = np.zeros(6, dtype=np.int64)
    for s in dataset.samples("train"):
        counts += np.bincount(read_label(s.label).ravel(), minlength=256)[:6]
    best = int(counts.argmax())
    matrix = ConfusionMatrix(6, threshold=0.0)
    for s in dataset.samples(split):
        label = torch.from_numpy(read_label(s.label).astype(np.int64))
        matrix.update_predictions(torch.full_like(label, best), label)
    return matrix.miou()


def test_tiny_training_learns_and_writes_the_run_folder(tmp_path):
    data = make_color_dataset(tmp_path / "toy", n=32, splits=("train", "train", "train", "val"))
    config = load_train_config("tiny", ["epochs=6", "workers=0"])
    result = train_run(tmp_path / "run", config, compose([data]))
    run = tmp_path / "run"
    for name in ("config.yaml", "composition.csv", "class_weights.json", "metrics.csv"):
        assert (run / name).is_file(), name
    for name in ("last.safetensors", "last.yaml", "best.safetensors", "state.pt"):
        assert (run / "checkpoints" / name).is_file(), name
    metrics = pd.read_csv(run / "metrics.csv")
    assert metrics["epoch"].tolist() == list(range(1, 7))
    assert {"iterations", "lr", "train_loss", "val_miou", "iou_sky", "seconds"} <= set(metrics)
    assert metrics["train_loss"].iloc[-1] < 0.8 * metrics["train_loss"].iloc[0]
    assert metrics["lr"].is_monotonic_decreasing
    assert metrics["val_miou"].max() > constant_predictor_miou(data) + 20
    assert result.best_miou == pytest.approx(metrics["val_miou"].max(), abs=1e-3)
    # best.safetensors holds the best epoch's weights and loads as a model of the ontology.
    model = load_model(run / "checkpoints" / "best.safetensors")
    assert model.ontology.classes == read_dataset(data).ontology.classes
    # The resolved config is itself a valid config.
    again = load_train_config(run / "config.yaml")
    assert again.epochs == 6 and again.model["encoder_kwargs"]["embed_dim"] == 64


def test_validation_interval_validates_every_nth_epoch_and_the_last(tmp_path):
    data = make_color_dataset(tmp_path / "toy", n=16, splits=("train", "train", "train", "val"))
    config = load_train_config("tiny", ["epochs=5", "workers=0", "validation.interval=2"])
    result = train_run(tmp_path / "run", config, compose([data]))
    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    validated = metrics["val_miou"].notna()
    assert validated.tolist() == [False, True, False, True, True]  # 2, 4 and the last
    assert metrics.loc[~validated, "iou_sky"].isna().all()
    # The best checkpoint is the best of the validated epochs: its weights are that epoch's.
    best_epoch = int(metrics.loc[metrics["val_miou"].idxmax(), "epoch"])
    assert result.best_miou == pytest.approx(metrics["val_miou"].max(), abs=1e-3)
    again = train_run(tmp_path / "upto", config, compose([data]), stop_after_epoch=best_epoch)
    assert again.epochs_done == best_epoch
    best = load_file(tmp_path / "run" / "checkpoints" / "best.safetensors")
    at_best = load_file(tmp_path / "upto" / "checkpoints" / "last.safetensors")
    assert _same_tensors(best, at_best)


def test_sparse_labels_train_without_nans(tmp_path):
    data = make_color_dataset(tmp_path / "sparse", n=16, sparsity=0.7)
    config = load_train_config("tiny", ["epochs=2", "workers=0"])
    result = train_run(tmp_path / "run", config, compose([data]))
    assert all(math.isfinite(r["train_loss"]) for r in result.metrics)
    assert all(torch.isfinite(v).all() for v in result.state_dict.values())
    assert result.metrics[-1]["val_miou"] is None  # no val split: no val mIoU, best = last


def _same_tensors(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _metrics_without_time(run) -> pd.DataFrame:
    return pd.read_csv(run / "metrics.csv").drop(columns=["seconds"])


def test_resume_after_an_epoch_cap_is_bit_identical(tmp_path):
    data = make_color_dataset(tmp_path / "toy", n=16, splits=("train", "train", "val"))
    config = load_train_config("tiny", ["epochs=3", *STOCHASTIC])
    train_run(tmp_path / "full", config, compose([data]))
    capped = train_run(tmp_path / "part", config, compose([data]), stop_after_epoch=1)
    assert capped.epochs_done == 1
    resumed = train_run(tmp_path / "part", resume=True)
    assert resumed.epochs_done == 3
    full_bytes = (tmp_path / "full/checkpoints/last.safetensors").read_bytes()
    assert (tmp_path / "part/checkpoints/last.safetensors").read_bytes() == full_bytes
    pd.testing.assert_frame_equal(
        _metrics_without_time(tmp_path / "part"), _metrics_without_time(tmp_path / "full")
    )


def _children(pid: int) -> list[int]:
    path = f"/proc/{pid}/task/{pid}/children"
    try:
        with open(path) as handle:
            return [int(p) for p in handle.read().split()]
    except OSError:
        return []


@pytest.mark.slow
def test_sigkill_then_resume_matches_an_uninterrupted_run(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=24, splits=("train", "train", "val"))
    args = ["train", "tiny", "--data", str(data), "--epochs", "5"]
    sets = ["--set", "workers=1", "--set", "model.decoder_dropout=0.1"]
    threads = str(torch.get_num_threads())
    env = dict(os.environ, OMP_NUM_THREADS=threads)
    run = tmp_path / "killed"
    process = start_fewshot([*args, "--out", run, *sets], env=env, cwd=REPO)
    state = run / "checkpoints" / "state.pt"
    deadline = time.monotonic() + 120
    while not state.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    children = _children(process.pid)  # DataLoader workers would outlive their killed parent
    process.send_signal(signal.SIGKILL)
    process.wait()
    for pid in children:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    stderr = process.output()[1]
    process.close()
    assert state.exists(), stderr
    done_before = len(pd.read_csv(run / "metrics.csv"))
    # The requeued job's command (a command that changes the run is refused, issue 31).
    result = cli(*args, "--out", run, *sets, "--resume")
    assert result.code == 0, result.stderr
    assert cli(*args, "--out", tmp_path / "whole", *sets).code == 0
    # Killed mid-epoch or between files: no duplicate rows, the same weights to the bit.
    metrics = _metrics_without_time(run)
    assert metrics["epoch"].tolist() == [1, 2, 3, 4, 5]
    assert 1 <= done_before < 5  # the kill interrupted the run
    pd.testing.assert_frame_equal(metrics, _metrics_without_time(tmp_path / "whole"))
    assert _same_tensors(
        load_file(run / "checkpoints/last.safetensors"),
        load_file(tmp_path / "whole/checkpoints/last.safetensors"),
    )


def test_in_biome_composition_through_the_cli(tmp_path, cli):
    out = make_color_dataset(tmp_path / "out", n=8)
    inside = make_color_dataset(tmp_path / "in", n=20, seed=2)
    result = cli(
        "train", "tiny", "--data", out, "--in-biome", inside, "--shots", "10",
        "--out", tmp_path / "run", "--epochs", "1", "--set", "workers=0", "--set", "seed=5",
    )  # fmt: skip
    assert result.code == 0, result.stderr
    assert "wrote" in result.stdout
    composition = pd.read_csv(tmp_path / "run" / "composition.csv")
    assert (composition["origin"] == "in_biome").sum() == 10
    assert ((composition["origin"] == "in_biome") & (composition["role"] == "val")).sum() == 2
    assert (composition["origin"] == "out_of_biome").sum() == 8
    assert load_train_config(tmp_path / "run" / "config.yaml").seed == 5


def test_in_biome_share_reaches_the_sampler_with_the_composition_origins(tmp_path, monkeypatch):
    """The trainer tells the sampler which training samples are the in-biome shots."""
    import fewshot_seg.train.loop as loop

    seen = {}
    real = loop.make_sampler

    def spy(*args, **kwargs):
        seen["in_biome"] = list(kwargs["in_biome"])
        seen["sampler"] = real(*args, **kwargs)
        return seen["sampler"]

    monkeypatch.setattr(loop, "make_sampler", spy)
    out = make_color_dataset(tmp_path / "out", n=8)
    inside = make_color_dataset(tmp_path / "in", n=20, seed=2)
    config = load_train_config("tiny", ["epochs=1", "workers=0", "sampling.in_biome_share=0.5"])
    composition = compose([out], in_biome=inside, shots=10, seed=1)
    train_run(tmp_path / "run", config, composition)
    trained = composition.of_role("train")
    assert seen["in_biome"] == [it.origin == "in_biome" for it in trained]
    assert sum(seen["in_biome"]) == 8
    draws = [i for _, i in seen["sampler"]]
    assert sum(seen["in_biome"][i] for i in draws) == round(0.5 * len(trained))


def test_clip_grad_norm_bounds_every_step(tmp_path, monkeypatch):
    """optimizer.clip_grad_norm clips the gradients' global norm before each step."""
    import fewshot_seg.train.loop as loop

    norms = []
    real = torch.nn.utils.clip_grad_norm_

    def spy(parameters, max_norm):
        parameters = list(parameters)
        norms.append(float(real(parameters, max_norm)))
        grads = [p.grad for p in parameters if p.grad is not None]
        after = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
        assert after <= max_norm * (1 + 1e-4)
        return norms[-1]

    monkeypatch.setattr(loop.torch.nn.utils, "clip_grad_norm_", spy)
    data = make_color_dataset(tmp_path / "d", n=8)
    fixed = ["epochs=2", "workers=0", "batch_size=4"]
    train_run(tmp_path / "off", load_train_config("tiny", fixed), compose([data]))
    assert norms == []  # off by default (the paper's appendix)
    config = load_train_config("tiny", [*fixed, "optimizer.clip_grad_norm=0.01"])
    train_run(tmp_path / "on", config, compose([data]))
    assert len(norms) == 2 * 2  # every optimizer step: 8 samples / batch 4, two epochs
    assert max(norms) > 0.01  # the gradients were larger than the bound, so it clipped
    with pytest.raises(Exception, match="clip_grad_norm"):
        load_train_config("tiny", ["optimizer.clip_grad_norm=0"])


def test_config_overrides_and_explicit_class_weights(tmp_path):
    config = load_train_config(
        "paper", ["optimizer.lr=0.01", "augment.crop=null", "model.pretrained=false"]
    )
    assert config.optimizer.lr == 0.01 and config.augment.crop is None
    assert config.batch_size == 16 and config.epochs == 110 and config.schedule.power == 0.9
    assert config.augment.scale == (1440, 900) and config.augment.crop_prob == 0.5
    assert config.model["encoder"] == "vit_small_patch16_384.augreg_in21k_ft_in1k"
    swapped = load_train_config("paper", ["model=segmenter_tiny"])
    assert swapped.model["encoder_kwargs"]["embed_dim"] == 64 and swapped.pretrained is False
    data = make_color_dataset(tmp_path / "toy", n=8)
    config = load_train_config(
        "tiny", ["epochs=1", "workers=0", "loss.class_weights={sky: 3.0, water: 0.5}"]
    )
    train_run(tmp_path / "run", config, compose([data]))
    import json

    weights = json.loads((tmp_path / "run" / "class_weights.json").read_text())["weights"]
    assert weights == {
        "ground": 1,
        "grass": 1,
        "vegetation": 1,
        "obstacle": 1,
        "water": 0.5,
        "sky": 3,
    }


def test_bad_input_exits_2(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    run = tmp_path / "run"
    base = ["train", "tiny", "--data", data, "--epochs", "1", "--set", "workers=0"]
    assert_one_line_error(cli(*base, "--out", run, "--set", "optimizer.lrr=1"), "--set", "lrr")
    assert_one_line_error(cli(*base, "--out", run, "--set", "epochs=-1"), "epochs")
    assert_one_line_error(cli(*base, "--out", run, "--set", "nonsense"), "--set")
    assert_one_line_error(
        cli("train", "nosuchconfig", "--data", data, "--out", run), "nosuchconfig"
    )
    assert_one_line_error(cli("train", "tiny", "--data", tmp_path / "nope", "--out", run), "nope")
    assert_one_line_error(cli("train", "tiny", "--out", run), "--data")
    assert_one_line_error(cli(*base, "--out", run, "--shots", "3"), "--in-biome")
    assert_one_line_error(
        cli(*base, "--out", run, "--in-biome", data, "--shots", "50"), "50", "4 labelled"
    )
    assert_one_line_error(cli("train", "tiny", "--out", run, "--resume"), "nothing to resume")
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("model: segmenter_tiny\nepochs: [1\n")
    assert_one_line_error(cli("train", bad_yaml, "--data", data, "--out", run), "bad.yaml")
    assert not run.exists()  # nothing was written by the failed commands
    assert_one_line_error(
        cli(*base, "--out", run, "--set", "model.pretrained=missing.npz"), "missing.npz"
    )
    assert cli(*base, "--out", tmp_path / "ok").code == 0
    assert_one_line_error(cli(*base, "--out", tmp_path / "ok"), "already exists", "--resume")


def test_gradient_accumulation_matches_the_full_batch(tmp_path):
    """Batch 8 as 2 x 4 accumulated equals batch 8 in one step (dense, equal-size crops)."""
    data = make_color_dataset(tmp_path / "toy", n=16)
    fixed = ["epochs=2", "workers=0", "augment.scale=null", "augment.crop=null"]
    fixed += ["augment.flip_prob=0.0", "loss.class_weights=none"]
    one = train_run(tmp_path / "one", load_train_config("tiny", fixed), compose([data]))
    two = train_run(
        tmp_path / "two", load_train_config("tiny", [*fixed, "accumulate=2"]), compose([data])
    )
    assert one.metrics[-1]["iterations"] == two.metrics[-1]["iterations"] == 4
    for key, value in one.state_dict.items():
        assert torch.allclose(value, two.state_dict[key], atol=1e-5), key
    with pytest.raises(Exception, match="divisible"):
        train_run(tmp_path / "three", load_train_config("tiny", [*fixed, "accumulate=3"]),
                  compose([data]))  # fmt: skip


def test_unknown_encoder_is_a_one_line_error(tmp_path, cli):
    data = make_color_dataset(tmp_path / "toy", n=4)
    result = cli(
        "train", "tiny", "--data", data, "--out", tmp_path / "run",
        "--set", "model.encoder=no_such_vit",
    )  # fmt: skip
    assert_one_line_error(result, "no_such_vit")
    assert not (tmp_path / "run").exists()


def test_tensorboard_event_files_hold_each_epochs_loss_lr_and_val_miou(tmp_path):
    """Read back with TensorBoard's own reader (EventAccumulator), against metrics.csv."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    data = make_color_dataset(tmp_path / "toy", n=12, splits=("train", "train", "val"))
    train_run(tmp_path / "run", load_train_config("tiny", ["epochs=2", "workers=0"]),
              compose([data]))  # fmt: skip
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    for tag, column in (("train/loss", "train_loss"), ("train/lr", "lr"), ("val/miou", "val_miou")):
        scalars = events.Scalars(tag)
        assert [s.step for s in scalars] == metrics["epoch"].tolist(), tag
        # metrics.csv keeps 6 significant digits, the event file float32.
        np.testing.assert_allclose([s.value for s in scalars], metrics[column], rtol=1e-5)
