"""Per-camera class probabilities: precomputed ``semantics/`` files or a model.

Both sources answer ``nearest(camera, stamp)`` (the frame to use for a scan, within
``max_dt``) and ``get(camera, stamp)`` -> (C, H, W) float probabilities, NaN where there is
no measurement. Each keeps the last frame per camera, because consecutive scans of several
lidars use the same camera frame.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs.folder import LogFolder, SensorStream, read_semantics

if TYPE_CHECKING:
    import torch

    from fewshot_seg.evaluate.refine import GuidedRefinement


class _CachedSource:
    def __init__(self, streams: dict[str, SensorStream], max_dt_ns: int) -> None:
        self.streams = streams
        self.max_dt_ns = int(max_dt_ns)
        self._cache: dict[str, tuple[int, np.ndarray]] = {}
        self.frames_used: set[tuple[str, int]] = set()

    def cameras(self) -> list[str]:
        return list(self.streams)

    def nearest(self, camera: str, stamp: int) -> int | None:
        stream = self.streams.get(camera)
        return None if stream is None else stream.nearest(stamp, self.max_dt_ns)

    def prefetch(self, requests: list[tuple[str, int]]) -> None:
        """Make ``get`` cheap for these (camera, stamp) pairs (batched for a model)."""

    def get(self, camera: str, stamp: int) -> np.ndarray:
        cached = self._cache.get(camera)
        if cached is not None and cached[0] == stamp:
            return cached[1]
        probs = self._load([(camera, stamp)])[0]
        self._cache[camera] = (stamp, probs)
        self.frames_used.add((camera, stamp))
        return probs

    def _load(self, requests: list[tuple[str, int]]) -> list[np.ndarray]:
        raise NotImplementedError


class PrecomputedSemantics(_CachedSource):
    """``semantics/<camera>/<stamp>.npy`` files of a log."""

    def __init__(self, log: LogFolder, num_classes: int, max_dt_ns: int) -> None:
        super().__init__(log.semantics, max_dt_ns)
        self.num_classes = num_classes

    def _load(self, requests: list[tuple[str, int]]) -> list[np.ndarray]:
        return [
            read_semantics(self.streams[camera].files[stamp], self.num_classes)
            for camera, stamp in requests
        ]


#: Bytes of a model's frame probabilities a process keeps for the next map of the same log:
#: ``fewshot map-eval`` rebuilds a map scan by scan and once more per compared fusion rule,
#: and the demo maps each drive by two rules; each would segment every frame again.
SEGMENTED_BYTES = 512 * 2**20
_segmented: OrderedDict[tuple[object, ...], np.ndarray] = OrderedDict()
# Maps are built from one worker thread (mapping/scans.py), but callers may build several.
_segmented_lock = threading.Lock()


def forget_segmented() -> None:
    """Drop every kept frame (a benchmark timing the model; a caller done with its logs)."""
    with _segmented_lock:
        _segmented.clear()


def _remember(key: tuple[object, ...], probs: np.ndarray) -> None:
    """Keep ``probs`` (read-only) under ``key``; the least recently used go past the bound."""
    probs.setflags(write=False)
    with _segmented_lock:
        _segmented[key] = probs
        total = sum(p.nbytes for p in _segmented.values())
        while total > SEGMENTED_BYTES and len(_segmented) > 1:
            _, dropped = _segmented.popitem(last=False)
            total -= dropped.nbytes


def _recall(key: tuple[object, ...]) -> np.ndarray | None:
    """The kept frame of ``key`` (now the most recently used), or None."""
    with _segmented_lock:
        probs = _segmented.get(key)
        if probs is not None:
            _segmented.move_to_end(key)
        return probs


def _file_key(path: Path) -> tuple[object, ...]:
    """A file's identity for the memo: resolved path, inode, change and modification times, size.

    A file replaced (an atomic write is a new inode) or written again in place (a new
    change time, even on a file system whose modification times are coarse) is another key.
    """
    stat = path.stat()
    return (str(path.resolve()), stat.st_ino, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_size)


class ModelSemantics(_CachedSource):
    """Segment the log's camera images with a checkpoint (``fewshot_seg.model.load_model``).

    Images are normalised with mean = std = 0.5, resized to ``scale`` (width, height) when
    given, batched over the cameras of a scan (one batch per image size) and run in half
    precision on a GPU when there is one; the output is the softmax over classes, (C, H, W)
    float16 at the model's input size (projection scales pixel coordinates); with ``refine``,
    guided-filtered at the image's own size, with the image as stored for guide
    (:mod:`fewshot_seg.evaluate.refine`), and kept at that size. The process keeps
    what it computed (read-only, up to :data:`SEGMENTED_BYTES`), keyed by the checkpoint
    file, the size, the device and the image file, so that a second map of the same log by
    the same model segments nothing again and gets the same probabilities.
    """

    def __init__(
        self,
        log: LogFolder,
        checkpoint: Path,
        num_classes: int,
        max_dt_ns: int,
        device: str | None = None,
        scale: tuple[int, int] | None = None,
        refine: GuidedRefinement | None = None,
    ) -> None:
        # Imported here: mapping precomputed semantics needs no torch.
        from fewshot_seg.core.devices import select_device
        from fewshot_seg.model import load_model
        from fewshot_seg.model.io import checkpoint_file

        super().__init__(log.cameras, max_dt_ns)
        self.num_classes = num_classes
        self.checkpoint = Path(checkpoint)
        self.device = select_device(device or "auto")
        self.half = self.device.type == "cuda"
        # Probabilities stay at the model's size: projection scales pixel coordinates.
        self.scale = None if scale is None else (int(scale[0]), int(scale[1]))
        model = load_model(self.checkpoint).eval().to(self.device)
        self.model = model.half() if self.half else model
        self.refine = refine
        # The file load_model read (a run folder gives its checkpoint), and what else makes
        # its output differ: the size, the class count it is checked against, the device.
        self._model_key = (
            *_file_key(checkpoint_file(self.checkpoint)),
            self.scale,
            num_classes,
            str(self.device),
            self.half,
            refine,
        )

    def prefetch(self, requests: list[tuple[str, int]]) -> None:
        """Load the probabilities of several (camera, stamp) frames at once into the cache."""
        todo = [(c, s) for c, s in requests if self._cache.get(c, (None,))[0] != s]
        if len(todo) > 1:
            for (camera, stamp), probs in zip(todo, self._load(todo), strict=True):
                self._cache[camera] = (stamp, probs)
                self.frames_used.add((camera, stamp))

    def _load(self, requests: list[tuple[str, int]]) -> list[np.ndarray]:
        keys = [(*self._model_key, *_file_key(self.streams[c].files[s])) for c, s in requests]
        found = [_recall(key) for key in keys]
        todo = [i for i, probs in enumerate(found) if probs is None]
        segmented: dict[int, np.ndarray] = {}
        if todo:
            for i, probs in zip(todo, self._segment([requests[i] for i in todo]), strict=True):
                _remember(keys[i], probs)
                segmented[i] = probs
        return [segmented[i] if probs is None else probs for i, probs in enumerate(found)]

    def _refined(self, probs: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) probabilities at the model's size, refined at the images' own size.

        The guide is each (B, H, W, 3) uint8 image as stored, not as resized for the model,
        and the output is (B, C, H, W), as ``fewshot eval --refine`` scores it: the window
        is one patch of the model's grid at that size.
        """
        import torch

        assert self.refine is not None
        size = (images.shape[1], images.shape[2])
        model_width = probs.shape[3]
        if tuple(probs.shape[2:]) != size:
            probs = torch.nn.functional.interpolate(
                probs, size=size, mode="bilinear", align_corners=False
            )
        patch = int(self.model.patch_size[1])
        return self.refine.apply(
            probs, images.permute(0, 3, 1, 2), patch=patch, input_width=model_width
        )

    def _segment(self, requests: list[tuple[str, int]]) -> list[np.ndarray]:
        import torch

        from fewshot_seg.formats.images import read_rgb

        images = [read_rgb(self.streams[c].files[s]) for c, s in requests]
        out: dict[int, np.ndarray] = {}  # image index -> its probabilities
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, image in enumerate(images):
            by_size.setdefault(image.shape[:2], []).append(i)
        dtype = torch.float16 if self.half else torch.float32
        for members in by_size.values():
            batch = torch.from_numpy(np.stack([images[i] for i in members])).to(self.device)
            x = (batch.permute(0, 3, 1, 2).to(dtype) / 255.0 - 0.5) / 0.5
            if self.scale is not None:
                width, height = self.scale
                x = torch.nn.functional.interpolate(
                    x, size=(height, width), mode="bilinear", align_corners=False
                )
            with torch.inference_mode():
                logits = self.model(x)
            if logits.ndim != 4 or logits.shape[1] != self.num_classes:
                raise FewshotError(
                    self.checkpoint,
                    f"model gives {tuple(logits.shape)} logits; the log's ontology has "
                    f"{self.num_classes} classes",
                )
            probs = torch.softmax(logits.float(), dim=1)
            if self.refine is not None:
                probs = self._refined(probs, batch)
            arrays = probs.to(torch.float16).cpu().numpy()
            for k, i in enumerate(members):
                out[i] = arrays[k]
        return [out[i] for i in range(len(images))]  # by_size holds every image once
