"""The sections of an mmseg config that ``--from-mmseg`` maps (:mod:`.from_mmseg`).

Each function reads one part (model, optimiser and schedule, data pipeline) and refuses by
name every option that changes training and that ``fewshot train`` does not reproduce.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.train.mmseg_config import SectionReader, is_url, pair_wh

#: Backbone options the encoder reproduces only at these values (mmseg's Segmenter's).
_BACKBONE_FIXED = {
    "in_channels": (3,),
    "with_cls_token": (True,),
    "output_cls_token": (False,),
    "patch_norm": (False,),
    "pre_norm": (False,),
    "final_norm": (True,),
    "num_fcs": (2,),
    "attn_drop_rate": (0, 0.0),
    "patch_pad": ("corner",),
    "patch_bias": (True,),
}


def loss_section(cfg: dict[str, Any], where: Path, notes: list[str]) -> dict[str, Any]:
    """``loss``: the decode head's ``CrossEntropyLoss``, and a ``LovaszLoss`` beside it."""
    model = SectionReader(where, "model", cfg.get("model"))
    head = SectionReader(where, "model.decode_head", model.get("decode_head"))
    losses = head.get("loss_decode", {"type": "CrossEntropyLoss"})
    lovasz_weight = 0.0
    if isinstance(losses, list | tuple):
        kinds = [item.get("type") if isinstance(item, dict) else None for item in losses]
        # key=str: a loss without a type (None) beside a named one sorts too.
        if sorted(kinds, key=str) == ["CrossEntropyLoss", "LovaszLoss"]:
            lovasz_weight = _lovasz_weight(where, losses[kinds.index("LovaszLoss")])
            losses = losses[kinds.index("CrossEntropyLoss")]
        elif len(losses) != 1:
            raise head.refuse(
                "loss_decode", f"{len(losses)} losses; a CrossEntropyLoss and a LovaszLoss only"
            )
        else:
            losses = losses[0]
    loss = SectionReader(where, "model.decode_head.loss_decode", losses)
    loss.only("type", "CrossEntropyLoss")
    loss.only("use_sigmoid", False, default=False)
    loss.only("use_mask", False, default=False)
    loss.only("loss_weight", 1.0, 1, default=1.0)
    loss.only("reduction", "mean", default="mean")
    weights = loss.get("class_weight")
    if weights is not None and not isinstance(weights, list | tuple):
        raise loss.refuse(f"class_weight={weights!r}", "give the weights as a list")
    non_ignore = loss.get("avg_non_ignore", False)
    if not non_ignore:
        normalise_by = "all_pixels"
        notes.append("avg_non_ignore=False: the mean is over all pixels, unlabelled ones too")
    elif weights is not None:
        normalise_by = "class_weights"
        notes.append(
            "class_weight with avg_non_ignore=True: divided by the sum of the labelled "
            "pixels' weights (mmseg >= 1.2); mmseg <= 1.1 divides by their number: "
            "--set loss.normalise_by=labelled_pixels"
        )
    else:
        normalise_by = "labelled_pixels"
    return {
        "class_weights": [float(w) for w in weights] if weights is not None else "none",
        "normalise_by": normalise_by,
        "lovasz_weight": lovasz_weight,
    }


def _lovasz_weight(where: Path, options: dict[str, Any]) -> float:
    """The ``loss_weight`` of a ``LovaszLoss`` that ``loss.lovasz_weight`` reproduces."""
    lovasz = SectionReader(where, "model.decode_head.loss_decode", options)
    lovasz.only("loss_type", "multi_class", default="multi_class")
    lovasz.only("classes", "present", default="present")
    lovasz.only("per_image", False, default=False)
    lovasz.only("reduction", "none", default="mean")
    lovasz.only("class_weight", None, default=None)
    weight = lovasz.get("loss_weight", 1.0)
    if not isinstance(weight, int | float) or weight < 0:
        raise lovasz.refuse(f"loss_weight={weight!r}", "a number >= 0")
    return float(weight)


def model_section(cfg: dict[str, Any], where: Path, notes: list[str]) -> dict[str, Any]:
    """The ``model:`` mapping (origin mmseg) from ``model`` and its data preprocessor."""
    model = SectionReader(where, "model", cfg.get("model"))
    model.only("type", "EncoderDecoder", default="EncoderDecoder")
    if model.get("auxiliary_head"):
        raise model.refuse("auxiliary_head", "Segmenter's mask head only")
    backbone = SectionReader(where, "model.backbone", model.get("backbone"))
    backbone.only("type", "VisionTransformer", default="VisionTransformer")
    for key, allowed in _BACKBONE_FIXED.items():
        if key in backbone.values:
            backbone.only(key, *allowed)
    act = SectionReader(where, "model.backbone.act_cfg", backbone.get("act_cfg"))
    act.only("type", "GELU", default="GELU")
    layers = int(backbone.get("num_layers", 12))
    if backbone.get("out_indices", -1) not in (-1, layers - 1, [layers - 1], (layers - 1,)):
        raise backbone.refuse(f"out_indices={backbone.get('out_indices')!r}", "the last layer")
    width = int(backbone.get("embed_dims", 768))
    size = backbone.get("img_size", 224)
    out: dict[str, Any] = {
        "encoder": "vit_base_patch16_224",
        "image_size": pair_wh(size, where, "model.backbone.img_size")[::-1],
        "encoder_kwargs": {
            "embed_dim": width,
            "depth": layers,
            "num_heads": int(backbone.get("num_heads", 12)),
            "patch_size": int(backbone.get("patch_size", 16)),
            "mlp_ratio": float(backbone.get("mlp_ratio", 4)),
            "qkv_bias": bool(backbone.get("qkv_bias", True)),
        },
        "dropout": float(backbone.get("drop_rate", 0.0)),
        "drop_path_rate": float(backbone.get("drop_path_rate", 0.1)),
        "encoder_norm_eps": float(
            SectionReader(where, "model.backbone.norm_cfg", backbone.get("norm_cfg")).get(
                "eps", 1e-6
            )
        ),
        "pos_embed_interpolation": backbone.only(
            "interpolate_mode", "bicubic", "bilinear", default="bicubic"
        ),
        "origin": "mmseg",
    }
    head = SectionReader(where, "model.decode_head", model.get("decode_head"))
    head.only("type", "SegmenterMaskTransformerHead")
    head.only("in_channels", width, default=width)
    head.only("attn_drop_rate", 0, 0.0, default=0.0)
    head.only("drop_rate", 0, 0.0, default=0.0)
    head.only("ignore_index", 255, default=255)
    head.only("align_corners", False, default=False)
    head.only("sampler", None, default=None)
    SectionReader(where, "model.decode_head.act_cfg", head.get("act_cfg")).only(
        "type", "GELU", default="GELU"
    )
    decoder_width = int(head.get("embed_dims", width))
    if head.get("num_classes") is not None:
        notes.append(f"num_classes={head.get('num_classes')}: the training data's ontology decides")
    out.update(
        decoder_layers=int(head.get("num_layers", 2)),
        decoder_heads=int(head.get("num_heads", max(1, decoder_width // 64))),
        decoder_mlp_ratio=float(head.get("mlp_ratio", 4)),
        decoder_dropout=0.0,
        decoder_drop_path_rate=float(head.get("drop_path_rate", 0.1)),
        decoder_norm_eps=float(
            SectionReader(where, "model.decode_head.norm_cfg", head.get("norm_cfg")).get(
                "eps", 1e-5
            )
        ),
    )
    if decoder_width != width:
        out["decoder_width"] = decoder_width
    pre = SectionReader(
        where, "data_preprocessor", model.get("data_preprocessor") or cfg.get("data_preprocessor")
    )
    if not pre.get("bgr_to_rgb", False):
        raise pre.refuse("bgr_to_rgb=False", "training images are fed as RGB")
    pre.only("pad_val", 0, default=0)
    pre.only("seg_pad_val", 255, default=255)
    out["mean"] = [float(v) / 255 for v in pre.get("mean", [127.5] * 3)]
    out["std"] = [float(v) / 255 for v in pre.get("std", [127.5] * 3)]
    test = SectionReader(where, "model.test_cfg", model.get("test_cfg"))
    if test.get("mode", "whole") == "slide":
        out["slide_window"] = list(pair_wh(test.get("crop_size"), where, "crop_size")[::-1])
        out["slide_stride"] = list(pair_wh(test.get("stride"), where, "stride")[::-1])
    init = SectionReader(where, "model.backbone.init_cfg", backbone.get("init_cfg"))
    pretrained = model.get("pretrained") or init.get("checkpoint")
    out["pretrained"] = pretrained if isinstance(pretrained, str) else False
    if is_url(pretrained):
        notes.append(f"model.pretrained is the download {pretrained}")
    return out


def _scheduler(cfg: dict[str, Any], where: Path, total: int | None) -> dict[str, Any]:
    schedulers = cfg.get("param_scheduler")
    if schedulers is None:
        return {"power": 0.0, "min_lr": 0.0}  # a constant lr
    if isinstance(schedulers, dict):
        schedulers = [schedulers]
    if not isinstance(schedulers, list | tuple) or len(schedulers) != 1:
        raise FewshotError(
            where, "param_scheduler: only one PolyLR is supported by fewshot train (no warm-up)"
        )
    poly = SectionReader(where, "param_scheduler", schedulers[0])
    poly.only("type", "PolyLR")
    poly.only("begin", 0, default=0)
    poly.only("by_epoch", False, default=True)  # mmengine's default decays per epoch
    if "eta_min_ratio" in poly.values:
        raise poly.refuse("eta_min_ratio", "give eta_min")
    if total is None:
        raise poly.refuse("end", "a PolyLR per iteration goes with an IterBasedTrainLoop")
    if poly.get("end") != total:
        raise poly.refuse(f"end={poly.get('end')!r}", f"the whole run, max_iters={total}")
    return {"power": float(poly.get("power", 1.0)), "min_lr": float(poly.get("eta_min", 0.0))}


def optimiser_sections(
    cfg: dict[str, Any], where: Path, *, epochs: int | None, notes: list[str]
) -> dict[str, Any]:
    """``optimizer``, ``schedule``, ``epochs``, ``accumulate`` and ``amp``."""
    wrapper = SectionReader(where, "optim_wrapper", cfg.get("optim_wrapper"))
    kind = wrapper.only("type", "OptimWrapper", "AmpOptimWrapper", default="OptimWrapper")
    for key in ("paramwise_cfg", "constructor"):
        if wrapper.get(key):
            raise wrapper.refuse(key, "one lr and weight decay for every parameter")
    optimizer = SectionReader(where, "optim_wrapper.optimizer", wrapper.get("optimizer"))
    optimizer.only("type", "SGD")
    optimizer.only("nesterov", False, default=False)
    optimizer.only("dampening", 0, 0.0, default=0)
    clip = SectionReader(where, "optim_wrapper.clip_grad", wrapper.get("clip_grad"))
    if clip.values:
        clip.only("norm_type", 2, 2.0, default=2)
    out: dict[str, Any] = {
        "optimizer": {
            "lr": float(optimizer.get("lr", 0.01)),
            "momentum": float(optimizer.get("momentum", 0.0)),
            "weight_decay": float(optimizer.get("weight_decay", 0.0)),
            "clip_grad_norm": float(clip.get("max_norm")) if clip.values else None,
        },
        "accumulate": int(wrapper.get("accumulative_counts", 1)),
        "amp": kind == "AmpOptimWrapper",
    }
    loop = SectionReader(where, "train_cfg", cfg.get("train_cfg"))
    loop_kind = loop.only(
        "type", "IterBasedTrainLoop", "EpochBasedTrainLoop", default="EpochBasedTrainLoop"
    )
    total = None
    if loop_kind == "IterBasedTrainLoop":
        total = int(loop.get("max_iters", 0))
        if total < 1:
            raise loop.refuse("max_iters", "a number of iterations")
        if epochs is None:
            raise loop.refuse(
                f"max_iters={total}", "it counts epochs: give --epochs N for the data you train on"
            )
        notes.append(f"max_iters={total}: {epochs} epochs (--epochs); PolyLR spans them")
        out["epochs"] = epochs
    else:
        out["epochs"] = epochs or int(loop.get("max_epochs", 0)) or None
    interval = _val_interval(loop, total, out["epochs"], notes)
    if interval is not None:
        out["validation"] = {"interval": interval}
    out["schedule"] = _scheduler(cfg, where, total)
    return out


def _val_interval(
    loop: SectionReader, total: int | None, epochs: int | None, notes: list[str]
) -> int | None:
    """``validation.interval`` (epochs) from ``train_cfg.val_interval`` (None: not given).

    An ``EpochBasedTrainLoop`` counts it in epochs (mmengine's default 1); an
    ``IterBasedTrainLoop`` in iterations, which become the same share of the epochs
    (16000 of 160000 iterations: every tenth epoch), at least 1 and at most all of them.
    """
    # Validation from the start, at one interval: a later start or a changing interval
    # would choose the best checkpoint among other epochs than the run validates here.
    loop.only("val_begin", 1, default=1)
    if loop.get("dynamic_intervals"):
        raise loop.refuse("dynamic_intervals", "one val_interval for the whole run")
    given = loop.get("val_interval")
    if given is None:
        return None
    if not isinstance(given, int) or isinstance(given, bool) or given < 1:
        raise loop.refuse(f"val_interval={given!r}", "a positive whole number")
    if total is None:
        return given
    interval = given if epochs is None else min(epochs, max(1, round(given / total * epochs)))
    notes.append(f"val_interval={given} of max_iters={total}: every {interval} epochs")
    return interval


#: ``PhotoMetricDistortion``'s arguments (mmseg 1.2.2), all of which ``augment.photometric`` has.
_PHOTOMETRIC_KEYS = ("brightness_delta", "contrast_range", "saturation_range", "hue_delta")


def _photometric(transform: SectionReader) -> dict[str, Any]:
    """``augment.photometric`` from a ``PhotoMetricDistortion`` step (absent keys: defaults)."""
    for key in transform.values:
        if key not in ("type", *_PHOTOMETRIC_KEYS):
            raise transform.refuse(
                key, f"PhotoMetricDistortion takes {', '.join(_PHOTOMETRIC_KEYS)}"
            )
    out: dict[str, Any] = {}
    for key in _PHOTOMETRIC_KEYS:
        value = transform.get(key)
        if value is not None:
            out[key] = list(value) if isinstance(value, list | tuple) else value
    return out


def data_sections(cfg: dict[str, Any], where: Path, notes: list[str]) -> dict[str, Any]:
    """``batch_size``, ``sampling`` and ``augment`` from ``train_dataloader``."""
    loader = SectionReader(where, "train_dataloader", cfg.get("train_dataloader"))
    sampler = SectionReader(where, "train_dataloader.sampler", loader.get("sampler"))
    shuffle = sampler.get("shuffle", True)
    dataset = SectionReader(where, "train_dataloader.dataset", loader.get("dataset"))
    if dataset.get("type") in ("RepeatDataset", "ConcatDataset", "MultiImageMixDataset"):
        raise dataset.refuse(f"type={dataset.get('type')!r}", "the data comes from --data")
    augment: dict[str, Any] = {"scale": None, "crop": None, "crop_prob": 0.0, "flip_prob": 0.0}
    for index, step in enumerate(dataset.get("pipeline") or []):
        transform = SectionReader(where, f"train_dataloader.dataset.pipeline[{index}]", step)
        kind = transform.get("type")
        if kind in ("LoadImageFromFile", "PackSegInputs"):
            continue
        if kind == "LoadAnnotations":
            transform.only("reduce_zero_label", False, None, default=None)
        elif kind in ("RandomResize", "Resize"):
            transform.only("keep_ratio", True, default=False)
            scale = transform.get("scale")
            if not (isinstance(scale, list | tuple) and len(scale) == 2):
                raise transform.refuse(f"scale={scale!r}", "one (width, height)")
            if not all(isinstance(v, int | float) for v in scale):
                raise transform.refuse(f"scale={scale!r}", "one (width, height)")
            augment["scale"] = [int(scale[0]), int(scale[1])]
            ratio = transform.get("ratio_range") if kind == "RandomResize" else None
            augment["ratio_range"] = list(ratio) if ratio else [1.0, 1.0]
        elif kind == "RandomCrop":
            augment["crop"] = pair_wh(transform.get("crop_size"), where, "crop_size")
            augment["crop_prob"] = 1.0
            augment["cat_max_ratio"] = float(transform.get("cat_max_ratio", 1.0))
            transform.only("ignore_index", 255, default=255)
        elif kind == "RandomFlip":
            transform.only("direction", "horizontal", default="horizontal")
            augment["flip_prob"] = float(transform.get("prob", 0.5))
        elif kind == "PhotoMetricDistortion":
            augment["photometric"] = _photometric(transform)
        else:
            raise transform.refuse(
                f"type={kind!r}", "resize, crop, flip and PhotoMetricDistortion only"
            )
    if augment["crop"] is not None:
        notes.append("RandomCrop crops every image (crop_prob 1.0; the paper's is 0.5)")
    batch = int(loader.get("batch_size", 1))
    notes.append(
        f"batch_size: mmseg's {batch} per GPU x accumulative_counts (one process); give "
        "--set batch_size=N for the GPUs it ran on"
    )
    accumulate = SectionReader(where, "optim_wrapper", cfg.get("optim_wrapper")).get(
        "accumulative_counts", 1
    )
    return {
        "batch_size": batch * int(accumulate),
        "sampling": {"mode": "uniform" if shuffle else "sequential"},
        "augment": augment,
    }
