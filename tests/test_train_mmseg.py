"""`fewshot train` is mmsegmentation's optimisation, shown by mmseg's own Runner.

The fixture (tests/fixtures/mmseg_train/, made by its make_fixture.py with mmseg 1.2.2 and
1.1.2) holds a tiny Segmenter's initial weights, 10 sparse-label images, and for each mmseg
version the loss and lr of each of 20 Runner iterations (the paper's optimiser: SGD, lr 0.001,
momentum 0.9, weight decay 0, PolyLR power 0.9 per iteration down to 1e-5; CrossEntropyLoss
with median-frequency class weights, ``avg_non_ignore=True``, ignore 255) and the final
weights; and mmseg's ``IoUMetric`` of the 1.2.2 model's predictions.

``fewshot train`` (``train_run``, the paper config with augmentation off and the fixed order)
starts from the same weights, trains on the same batches and must give every iteration's
loss within 1e-4 relative, the same lr, and final weights within 1e-4 (of each tensor's
scale, and of how far training moved it). Each knob that decides the optimisation, changed
alone, must break that (the negative controls).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import assert_one_line_error

from fewshot_seg.formats.dataset import DatasetInfo, DatasetWriter
from fewshot_seg.formats.images import write_rgb
from fewshot_seg.model import load_model
from fewshot_seg.model.mmseg_keys import convert_mmseg_state_dict
from fewshot_seg.model.pth import read_pth
from fewshot_seg.train import compose, load_train_config, train_run
from fewshot_seg.train import loop as train_loop
from fewshot_seg.train.config import PhotometricConfig, TrainConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FIXTURE = Path(__file__).parent / "fixtures" / "mmseg_train"
TOLERANCE = 1e-4
#: The fixture's mmseg versions and the ``loss.normalise_by`` each one's loss is.
VERSIONS = {"mmseg122": "class_weights", "mmseg112": "labelled_pixels"}


@cache
def fixture_data() -> dict[str, np.ndarray]:
    return dict(np.load(FIXTURE / "data.npz"))


@cache
def runner(version: str) -> dict[str, np.ndarray]:
    return dict(np.load(FIXTURE / f"runner_{version}.npz"))


def ours(state: dict[str, np.ndarray | torch.Tensor]) -> dict[str, torch.Tensor]:
    """Mmseg-named weights under this project's names."""
    tensors = {k.removeprefix("param/"): torch.as_tensor(v) for k, v in state.items()}
    return convert_mmseg_state_dict(tensors)


@cache
def initial_state() -> dict[str, torch.Tensor]:
    checkpoint = read_pth(FIXTURE / "initial.pth", "mmseg")
    return ours(checkpoint["state_dict"])


def write_dataset(root: Path, labels: np.ndarray | None = None) -> Path:
    """The fixture's images and labels as a dataset folder, in the Runner's order."""
    data = fixture_data()
    labels = data["labels"] if labels is None else labels
    info = DatasetInfo(name=root.name, ontology="offroad6", biome="fixture")
    with DatasetWriter(root, info) as writer:
        for i, (image, label) in enumerate(zip(data["images"], labels, strict=True)):
            sid = f"s{i:03d}"
            rel = writer.image_relpath(sid, ".png")
            write_rgb(writer.root / rel, image)
            writer.add(id=sid, image=rel, label=writer.write_label(sid, label), split="train")
    return root


def model_section() -> str:
    """``--set model=...``: the fixture's architecture, as the mmseg import reads it."""
    config = load_model(FIXTURE / "initial.pth").config.to_dict()
    config.pop("n_cls")
    return "model=" + json.dumps({**config, "pretrained": False})


def mmseg_run_config(*overrides: str):
    """The paper config on the fixture: its batches, its start, no augmentation."""
    return load_train_config(
        "paper",
        [
            model_section(),
            f"load_from={FIXTURE / 'initial.pth'}",
            "epochs=4",  # 10 images, batch 2: 20 iterations
            "batch_size=2",
            "augment.scale=null",
            "augment.crop=null",
            "augment.flip_prob=0",
            "sampling.mode=sequential",
            "workers=0",
            "device=cpu",
            "amp=false",
            *overrides,
        ],
    )


@dataclass
class Trained:
    loss: np.ndarray  # (20,) each iteration's loss
    lr: np.ndarray  # (20,) the lr each iteration ran at
    state: dict[str, torch.Tensor]
    class_weights: list[float]


def train(root: Path, *overrides: str, labels: np.ndarray | None = None) -> Trained:
    """``fewshot train``'s own loop on the fixture (``train_run``), every step recorded."""
    events: list[dict] = []
    data = write_dataset(root / "data", labels)
    result = train_run(
        root / "run", mmseg_run_config(*overrides), compose([data]), progress=events.append
    )
    steps = [e for e in events if e["kind"] == "step"]
    weights = json.loads((root / "run" / "class_weights.json").read_text())["weights"]
    return Trained(
        loss=np.array([float(e["loss"]) for e in steps]),
        lr=np.array([e["lr"] for e in steps]),
        state=result.state_dict,
        class_weights=list(weights.values()),
    )


@dataclass
class Differences:
    """How far a training is from the Runner's, each as a relative error."""

    loss: float  # max over iterations of |ours - mmseg| / |mmseg|
    lr: float  # max over iterations of |ours - mmseg| / mmseg
    weights: float  # max over tensors of max |ours - mmseg| / max |mmseg|
    # max |ours - mmseg| / max |mmseg - initial|, over all weights: the error against how far
    # training moved them (per tensor that ratio is float32 rounding, 1 ulp, for a norm
    # weight of 1.2 that moved by 1e-3).
    updates: float

    def within(self, tolerance: float = TOLERANCE) -> bool:
        return max(self.loss, self.weights, self.updates) <= tolerance and self.lr <= 1e-12


def differences(trained: Trained, version: str) -> Differences:
    reference = runner(version)
    final = ours({k: v for k, v in reference.items() if k.startswith("param/")})
    start = initial_state()
    assert trained.state.keys() == final.keys()
    weights, largest_error, largest_move = 0.0, 0.0, 0.0
    for key, theirs in final.items():
        error = float((trained.state[key] - theirs).abs().max())
        weights = max(weights, error / float(theirs.abs().max().clamp_min(1e-12)))
        largest_error = max(largest_error, error)
        largest_move = max(largest_move, float((theirs - start[key]).abs().max()))
    assert len(trained.loss) == len(reference["loss"]) == 20
    return Differences(
        loss=float(np.max(np.abs(trained.loss - reference["loss"]) / np.abs(reference["loss"]))),
        lr=float(np.max(np.abs(trained.lr - reference["lr"]) / reference["lr"])),
        weights=weights,
        updates=largest_error / largest_move,
    )


@pytest.fixture(scope="module")
def default_run(tmp_path_factory) -> Trained:
    """The paper config as it is: mmseg 1.2.2's normalisation."""
    return train(tmp_path_factory.mktemp("default"))


def test_the_fixture_is_what_its_maker_says():
    data = fixture_data()
    labels = data["labels"]
    assert data["images"].shape == (10, 32, 32, 3) and labels.shape == (10, 32, 32)
    assert 0.4 < (labels == 255).mean() < 0.8  # sparse labels: every batch holds 255
    assert all((batch == 255).any() for batch in labels.reshape(5, 2, -1))
    for version in VERSIONS:
        reference = runner(version)
        assert reference["lr"][0] == 0.001 and reference["lr"][-1] == pytest.approx(1e-5)
        assert (np.diff(reference["loss"]) < 0).sum() >= 10  # it trains
    # The 1.2.2 and 1.1.2 Runners start alike and differ by the normalisation alone.
    assert runner("mmseg122")["loss"][0] != pytest.approx(runner("mmseg112")["loss"][0])


def test_fewshot_train_is_mmseg_122(default_run):
    """The paper config's defaults: mmseg >= 1.2's class-weighted mean."""
    np.testing.assert_allclose(
        default_run.class_weights, fixture_data()["class_weight"], rtol=1e-12
    )
    found = differences(default_run, "mmseg122")
    assert found.within(), found
    assert default_run.lr[0] == 0.001 and default_run.lr[-1] == 1e-5


def test_labelled_pixels_normalisation_is_mmseg_112(tmp_path):
    """``loss.normalise_by: labelled_pixels`` is mmseg 1.1's, and not 1.2's."""
    trained = train(tmp_path, "loss.normalise_by=labelled_pixels")
    found = differences(trained, "mmseg112")
    assert found.within(), found
    assert not differences(trained, "mmseg122").within()


def _old_poly_lr(base: float, *, min_lr: float, power: float, iteration: int, total: int) -> float:
    """The schedule before issue 28: horizon ``total`` instead of mmengine's ``total - 1``."""
    return (base - min_lr) * (1.0 - min(iteration / total, 1.0)) ** power + min_lr


#: One change at a time of what decides the optimisation: ``fewshot train`` must then miss
#: the Runner. (name, --set overrides, the difference that must exceed the tolerance).
CONTROLS = {
    "loss weighting: no class weights": (["loss.class_weights=none"], "loss"),
    "loss normalisation: labelled pixels": (["loss.normalise_by=labelled_pixels"], "loss"),
    "ignore handling: mean over all pixels": (["loss.normalise_by=all_pixels"], "loss"),
    "ignore handling: unlabelled pixels as class 0": ([], "loss"),
    "momentum 0.8": (["optimizer.momentum=0.8"], "updates"),
    "schedule: power 1": (["schedule.power=1.0"], "lr"),
    "schedule: the old horizon": ([], "lr"),
    "weight decay 0.0005": (["optimizer.weight_decay=0.0005"], "updates"),
}


@pytest.mark.parametrize("name", list(CONTROLS))
def test_negative_control(name, tmp_path, monkeypatch):
    overrides, measure = CONTROLS[name]
    labels = None
    if "class 0" in name:
        labels = np.where(fixture_data()["labels"] == 255, 0, fixture_data()["labels"])
    if "old horizon" in name:
        monkeypatch.setattr(train_loop, "poly_lr", _old_poly_lr)
    found = differences(train(tmp_path, *overrides, labels=labels), "mmseg122")
    assert not found.within(), found
    limit = 1e-12 if measure == "lr" else TOLERANCE
    assert getattr(found, measure) > 10 * limit, found


# --------------------------------------------------------------------------- evaluation


def _final_checkpoint(path: Path) -> Path:
    """The 1.2.2 Runner's final weights as an mmseg checkpoint (meta of initial.pth)."""
    meta = read_pth(FIXTURE / "initial.pth", "mmseg")["meta"]
    state = {
        k.removeprefix("param/"): torch.from_numpy(v)
        for k, v in runner("mmseg122").items()
        if k.startswith("param/")
    }
    torch.save({"meta": dict(meta), "state_dict": state}, path)
    return path


@pytest.mark.parametrize(("threshold", "rule"), [("0", "argmax"), ("0.5", "rule")])
def test_fewshot_eval_is_mmseg_iou_metric(tmp_path, cli, threshold, rule):
    """``fewshot eval`` of the Runner's model: mmseg's IoUMetric, pixel for pixel.

    With ``--threshold 0`` every count equals the metric's; with the 0.5 rule too, once
    mmseg's predictions below p 0.5 are set to 255 (docs/evaluation.md: an unassigned pixel
    is a false negative of its class, a prediction of none). Pixels mmseg decides by less
    than the tolerance (top-two logits, or p against 0.5) may go either way.
    """
    reference = dict(np.load(FIXTURE / "eval_mmseg122.npz"))
    labelled = fixture_data()["labels"] != 255
    near = reference["margin"] <= 2 * TOLERANCE
    if rule == "rule":
        near |= np.abs(reference["confidence"] - 0.5) <= TOLERANCE
    slack = int((near & labelled).sum())
    assert slack <= 0.01 * labelled.sum()
    checkpoint = _final_checkpoint(tmp_path / "final.pth")
    data = write_dataset(tmp_path / "data")
    report = tmp_path / "report"
    result = cli(
        "eval", checkpoint, data, "--out", report, "--threshold", threshold, "--split", "all"
    )
    assert result.code == 0, result.stderr
    table = pd.read_csv(report / "per_class.csv")
    intersect, union, predicted, label = reference[f"areas_{rule}"]
    assert np.abs(table["tp"] - intersect).max() <= slack
    assert np.abs(table["predicted_pixels"] - predicted).max() <= slack
    assert np.array_equal(table["labelled_pixels"], label)
    assert np.abs(table["tp"] + table["fp"] + table["fn"] - union).max() <= slack
    miou = json.loads((report / "metrics.json").read_text())["miou"]
    if slack == 0:  # then every count is mmseg's, and so is every IoU
        iou = table["tp"] / (table["tp"] + table["fp"] + table["fn"])
        np.testing.assert_allclose(iou, reference[f"iou_{rule}"], rtol=1e-6)  # mmseg: float32
        np.testing.assert_allclose(table["iou"], 100 * reference[f"iou_{rule}"], atol=5e-5)
        assert miou == pytest.approx(float(reference[f"miou_{rule}"]), abs=0.005)
    if rule == "rule":
        assert 0.1 < float(reference["assigned_fraction"]) < 0.9  # the rule decides pixels
        assert table["unassigned_pixels"].sum() > 0


# --------------------------------------------------------------------------- --from-mmseg


def _converted(tmp_path: Path, cli, source: Path, *args: str) -> Path:
    out = tmp_path / "from_mmseg.yaml"
    result = cli("train", "--from-mmseg", source, "--out", out, *args)
    assert result.code == 0, result.stderr
    return out


def test_from_mmseg_writes_the_runner_config_that_trains_as_the_runner(tmp_path, cli):
    """The config the 1.2.2 Runner ran, converted, is the same optimisation (within 1e-4)."""
    marker = tmp_path / "ran"
    source = tmp_path / "runner.py"
    # A statement that would leave a file behind if the config were executed.
    source.write_text(
        (FIXTURE / "config_mmseg122.py").read_text() + f"\nhook = open({str(marker)!r}, 'w')\n"
    )
    sets = [f"load_from={FIXTURE / 'initial.pth'}", "workers=0", "device=cpu"]
    out = _converted(tmp_path, cli, source, "--epochs", "4", *[f"--set={s}" for s in sets])
    assert not marker.exists()
    header = [line for line in out.read_text().splitlines() if line.startswith("#")]
    assert any("sum of the labelled pixels' weights" in line for line in header)
    config = load_train_config(out)
    assert config.loss.normalise_by == "class_weights" and config.sampling.mode == "sequential"
    assert (config.optimizer.lr, config.optimizer.momentum) == (0.001, 0.9)
    assert (config.schedule.power, config.schedule.min_lr) == (0.9, 1e-5)
    assert config.model["origin"] == "mmseg" and config.batch_size == 2
    events: list[dict] = []
    data = write_dataset(tmp_path / "data")
    result = train_run(tmp_path / "run", config, compose([data]), progress=events.append)
    steps = [e for e in events if e["kind"] == "step"]
    trained = Trained(
        loss=np.array([float(e["loss"]) for e in steps]),
        lr=np.array([e["lr"] for e in steps]),
        state=result.state_dict,
        class_weights=[],
    )
    found = differences(trained, "mmseg122")
    assert found.within(), found


#: One option fewshot train cannot reproduce each, over the Runner's config as _base_.
REFUSED = {
    "AdamW": ("optim_wrapper = dict(optimizer=dict(type='AdamW'))", "optimizer.type='AdamW'"),
    "paramwise_cfg": (
        "optim_wrapper = dict(paramwise_cfg=dict(custom_keys=dict(pos_embed=dict(decay_mult=0.))))",
        "paramwise_cfg",
    ),
    "warm-up": (
        "param_scheduler = [dict(type='LinearLR', begin=0, end=5), dict(type='PolyLR')]",
        "only one PolyLR",
    ),
    "another transform": (
        "train_dataloader = dict(dataset=dict(pipeline=[dict(type='RandomRotate', prob=0.5, "
        "degree=10)]))",
        "RandomRotate",
    ),
    "photometric option": (
        "train_dataloader = dict(dataset=dict(pipeline=[dict(type='PhotoMetricDistortion', "
        "prob=0.5)]))",
        "pipeline[0].prob",
    ),
    "auxiliary head": ("model = dict(auxiliary_head=dict(type='FCNHead'))", "auxiliary_head"),
    "ignore index": ("model = dict(decode_head=dict(ignore_index=254))", "ignore_index=254"),
    "BGR": ("model = dict(data_preprocessor=dict(bgr_to_rgb=False))", "bgr_to_rgb=False"),
    "sigmoid": (
        "model = dict(decode_head=dict(loss_decode=dict(use_sigmoid=True)))",
        "use_sigmoid=True",
    ),
    "Lovász per image": (
        "model = dict(decode_head=dict(loss_decode=[dict(type='CrossEntropyLoss'), "
        "dict(type='LovaszLoss', per_image=True, reduction='mean')]))",
        "per_image=True",
    ),
    "a third loss": (
        "model = dict(decode_head=dict(loss_decode=[dict(type='CrossEntropyLoss'), "
        "dict(type='LovaszLoss', reduction='none'), dict(type='DiceLoss')]))",
        "3 losses",
    ),
    # A loss without a type beside a named one: the two kinds are not sortable (was a TypeError).
    "a loss without a type": (
        "model = dict(decode_head=dict(loss_decode=[dict(type='CrossEntropyLoss'), "
        "dict(loss_weight=0.4)]))",
        "2 losses",
    ),
    "iterations": ("", "max_iters=20"),
    "download": ("load_from = None\nmodel = dict(pretrained='https://x.org/vit.pth')", "--set"),
}


@pytest.mark.parametrize("name", list(REFUSED))
def test_from_mmseg_refuses_what_it_cannot_honour(tmp_path, cli, name):
    line, named = REFUSED[name]
    source = tmp_path / "mine.py"
    source.write_text(f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\n{line}\n")
    out = tmp_path / "out.yaml"
    epochs = [] if name == "iterations" else ["--epochs", "4"]
    result = cli("train", "--from-mmseg", source, "--out", out, *epochs)
    assert_one_line_error(result, str(source), named)
    assert not out.exists()


def test_from_mmseg_reads_the_photometric_distortion_of_segmenters_pipeline(tmp_path, cli):
    """The train pipeline of mmseg's Segmenter configs ends in ``PhotoMetricDistortion``."""
    segmenters = (
        "dict(type='LoadImageFromFile'), dict(type='LoadAnnotations'), "
        "dict(type='RandomResize', scale=(2048, 512), ratio_range=(0.5, 2.0), keep_ratio=True), "
        "dict(type='RandomCrop', crop_size=(512, 512), cat_max_ratio=0.75), "
        "dict(type='RandomFlip', prob=0.5), "
    )

    def converted(steps: str, case: str) -> TrainConfig:
        folder = tmp_path / case
        folder.mkdir()
        source = folder / "mine.py"
        source.write_text(
            f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\nload_from = None\n"
            f"train_dataloader = dict(dataset=dict(pipeline=[{steps}]))\n"
        )
        return load_train_config(_converted(folder, cli, source, "--epochs", "4"))

    config = converted(segmenters + "dict(type='PhotoMetricDistortion')", "defaults")
    assert config.augment.photometric == PhotometricConfig()
    assert (config.augment.crop, config.augment.flip_prob) == ((512, 512), 0.5)
    given = "brightness_delta=10, contrast_range=(0.8, 1.2), hue_delta=4"
    config = converted(segmenters + f"dict(type='PhotoMetricDistortion', {given})", "given")
    assert config.augment.photometric == PhotometricConfig(
        brightness_delta=10, contrast_range=(0.8, 1.2), hue_delta=4
    )
    assert converted(segmenters, "without").augment.photometric is None


def test_from_mmseg_merges_base_files_as_mmengine(tmp_path, cli):
    """A relative ``_base_``, names assigned before, a dict merged key by key, ``_delete_``."""
    (tmp_path / "_base_").mkdir()
    (tmp_path / "_base_" / "runner.py").write_text((FIXTURE / "config_mmseg122.py").read_text())
    source = tmp_path / "mine.py"
    source.write_text(
        "_base_ = ['./_base_/runner.py']\n"
        "optimizer = dict(lr=0.002 * 2)\n"  # merged into the base's SGD: momentum kept
        "optim_wrapper = dict(optimizer=optimizer, clip_grad=dict(max_norm=1.0))\n"
        "param_scheduler = [dict(type='PolyLR', power=1.0, begin=0, end=20, by_epoch=False)]\n"
        "train_dataloader = dict(sampler=dict(_delete_=True, type='DefaultSampler'))\n"
        "load_from = None\n"
    )
    out = _converted(tmp_path, cli, source, "--epochs", "4")
    config = load_train_config(out)
    assert (config.optimizer.lr, config.optimizer.momentum) == (0.004, 0.9)
    assert config.optimizer.clip_grad_norm == 1.0
    assert (config.schedule.power, config.schedule.min_lr) == (1.0, 0.0)
    assert config.sampling.mode == "uniform"  # the base's shuffle=False was deleted
    assert config.load_from is None and config.model["encoder_kwargs"]["patch_size"] == 8


def test_from_mmseg_reads_a_lovasz_loss_beside_the_cross_entropy(tmp_path, cli):
    """Mmseg's ``loss_decode=[CrossEntropyLoss, LovaszLoss]`` (summed): ``loss.lovasz_weight``."""
    source = tmp_path / "mine.py"
    source.write_text(
        f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\n"
        "model = dict(decode_head=dict(loss_decode=[\n"
        "    dict(type='LovaszLoss', loss_type='multi_class', reduction='none', loss_weight=0.4),\n"
        "    dict(type='CrossEntropyLoss', use_sigmoid=False, avg_non_ignore=True),\n"
        "]))\nload_from = None\n"
    )
    config = load_train_config(_converted(tmp_path, cli, source, "--epochs", "4"))
    assert config.loss.lovasz_weight == 0.4
    assert config.loss.class_weights == "none" and config.loss.normalise_by == "labelled_pixels"
    source.write_text(f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\nload_from = None\n")
    (tmp_path / "plain").mkdir()
    plain = _converted(tmp_path / "plain", cli, source, "--epochs", "4")
    assert load_train_config(plain).loss.lovasz_weight == 0.0


def test_load_from_of_another_architecture_is_a_one_line_error(tmp_path, cli):
    data = write_dataset(tmp_path / "data")
    run = tmp_path / "run"
    sets = ["--set", f"load_from={FIXTURE / 'initial.pth'}", "--set", "workers=0"]
    result = cli("train", "tiny", "--data", data, "--out", run, "--epochs", "1", *sets)
    assert_one_line_error(result, "initial.pth", "load_from: not the model section's architecture")
    assert not run.exists()


def _poly(end: str) -> str:
    return f"param_scheduler = [dict(type='PolyLR', power=0.9, eta_min=1e-5, {end})]\n"


@pytest.mark.parametrize(
    ("loop", "epochs", "interval"),
    [
        ("type='IterBasedTrainLoop', max_iters=160000, val_interval=16000", 110, 11),
        ("type='IterBasedTrainLoop', max_iters=20, val_interval=10000", 4, 4),
        ("type='EpochBasedTrainLoop', max_epochs=30, val_interval=5", None, 5),
        ("type='EpochBasedTrainLoop', max_epochs=30", None, 1),
    ],
)
def test_from_mmseg_reads_the_validation_interval(tmp_path, cli, loop, epochs, interval):
    """``train_cfg.val_interval``: epochs, or an iteration loop's share of its iterations."""
    if "IterBased" in loop:
        iters = loop.split("max_iters=")[1].split(",")[0]
        schedule = _poly(f"begin=0, end={iters}, by_epoch=False")
    else:
        schedule = "param_scheduler = None\n"  # a constant lr (a PolyLR goes by iterations)
    source = tmp_path / "mine.py"
    source.write_text(
        f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\n"
        f"train_cfg = dict(_delete_=True, {loop})\n{schedule}load_from = None\n"
    )
    args = [] if epochs is None else ["--epochs", str(epochs)]
    config = load_train_config(_converted(tmp_path, cli, source, *args))
    assert config.validation.interval == interval


@pytest.mark.parametrize(
    ("option", "named"),
    [
        ("val_interval=0", "val_interval=0"),
        ("val_begin=8", "val_begin=8"),
        ("dynamic_intervals=[(10, 2)]", "dynamic_intervals"),
    ],
)
def test_from_mmseg_refuses_a_validation_schedule_it_cannot_keep(tmp_path, cli, option, named):
    source = tmp_path / "mine.py"
    source.write_text(
        f"_base_ = [{str(FIXTURE / 'config_mmseg122.py')!r}]\n"
        f"train_cfg = dict({option})\nload_from = None\n"
    )
    result = cli("train", "--from-mmseg", source, "--out", tmp_path / "o.yaml", "--epochs", "4")
    assert_one_line_error(result, str(source), named)
