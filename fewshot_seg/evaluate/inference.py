"""Inference of a Segmenter on whole images (mmsegmentation's test modes).

Whole-image or sliding-window, optional rescale, batching of same-sized images, half precision
on a GPU.

Images are decoded in worker threads while the model runs (decoding and torch both release
the GIL), so the pipeline costs little more than the bare forward passes.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar, cast

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from fewshot_seg.core.devices import select_device
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.evaluate.refine import GuidedRefinement

if TYPE_CHECKING:
    from fewshot_seg.model.segmenter import Segmenter

T = TypeVar("T")
R = TypeVar("R")

MODES = ("whole", "slide")

DEFAULT_WINDOW = (512, 512)
DEFAULT_STRIDE = (480, 480)
"""Sliding window and stride of mmseg's Segmenter configs: used when neither the options
nor the checkpoint (``SegmenterConfig.slide_window`` / ``slide_stride``) give them."""


@dataclass(frozen=True)
class InferenceOptions:
    """How a model is run on an image.

    Attributes:
        mode: ``whole`` (one forward of the whole image) or ``slide`` (windows, averaged).
        window: side of the square sliding window, pixels (after ``scale``); None: the
            checkpoint's own (an mmseg ``test_cfg.crop_size``), else 512.
        stride: step between windows, pixels (``stride < window`` overlaps them); None: the
            checkpoint's own when the window is too, else 480 (at most the window).
        scale: (width, height) the image is resized to before inference (bilinear); the
            logits are resized back to the image's size. None: as stored.
        batch: images (whole mode) or windows (slide mode) per forward pass.
        device: ``auto`` (cuda, then mps, then cpu) or a torch device name.
        half: float16 autocast; None = on CUDA only.
        refine: the guided filter applied to the probabilities
            (:mod:`fewshot_seg.evaluate.refine`), guided by the image at the probabilities'
            size; None = the model's own. Logits and embeddings are never refined.
    """

    mode: str = "whole"
    window: int | None = None
    stride: int | None = None
    scale: tuple[int, int] | None = None
    batch: int = 1
    device: str = "auto"
    half: bool | None = None
    refine: GuidedRefinement | None = None

    def check(self) -> None:
        """Raise :class:`FewshotError` naming the bad option."""
        if self.mode not in MODES:
            raise FewshotError("--mode", f"must be whole or slide, got {self.mode!r}")
        if self.window is not None and self.window < 1:
            raise FewshotError("--window", f"must be >= 1, got {self.window}")
        if self.stride is not None and self.stride < 1:
            raise FewshotError("--stride", f"must be >= 1, got {self.stride}")
        # Without --window the checkpoint's may apply (checked by slide_settings); a stride
        # past the default window needs --window said too.
        window = self.window if self.window is not None else DEFAULT_WINDOW[0]
        if self.stride is not None and self.stride > window:
            raise FewshotError("--stride", f"{self.stride} > --window {window} leaves gaps")
        if self.batch < 1:
            raise FewshotError("--batch", f"must be >= 1, got {self.batch}")


@dataclass(frozen=True)
class ScaleChoice:
    """The size an inference command resizes the images to, and why.

    Attributes:
        scale: (width, height), or None: the images as stored.
        source: ``--scale`` (the user's), ``checkpoint`` (the size the checkpoint was
            validated at) or ``stored`` (neither: the checkpoint records no size).
    """

    scale: tuple[int, int] | None
    source: str

    @property
    def text(self) -> str:
        """``256x128`` or ``their own size``, as the summary lines say it."""
        return f"{self.scale[0]}x{self.scale[1]}" if self.scale else "their own size"

    def notice(self, checkpoint: object) -> str | None:
        """The stderr line of a size the user did not ask for (None when they did, or none)."""
        if self.source != "checkpoint":
            return None
        return (
            f"{checkpoint}: images resized to {self.text}, the size this checkpoint was "
            "validated at (--scale WxH for another)"
        )


def choose_scale(checkpoint: object | None, given: tuple[int, int] | None) -> ScaleChoice:
    """The inference size of a command: ``--scale``, else the checkpoint's validation size.

    As mmsegmentation's test pipeline takes its scale from the model's config. A checkpoint
    that records no size (written before it was recorded, validated at the images' own size,
    or imported) runs on the images as stored, as it always did.

    Raises:
        FewshotError: a missing or unreadable checkpoint.
    """
    if given is not None:
        return ScaleChoice(given, "--scale")
    if checkpoint is None:
        return ScaleChoice(None, "stored")
    from fewshot_seg.model.io import checkpoint_scale

    recorded = checkpoint_scale(checkpoint)  # type: ignore[arg-type]
    if recorded is None or recorded.inference is None:
        return ScaleChoice(None, "stored")
    return ScaleChoice(recorded.inference, "checkpoint")


def _pair(value: int | tuple[int, int]) -> tuple[int, int]:
    return (value, value) if isinstance(value, int) else (int(value[0]), int(value[1]))


def slide_settings(
    options: InferenceOptions, config: Any
) -> tuple[tuple[int, int], tuple[int, int]]:
    """The (height, width) window and stride of slide mode, pixels.

    The options' own, else the checkpoint's (``config.slide_window`` / ``slide_stride``, from
    an mmseg ``test_cfg``), else :data:`DEFAULT_WINDOW` / :data:`DEFAULT_STRIDE`.

    Raises:
        FewshotError: a stride larger than the window (it would leave gaps).
    """
    stored = getattr(config, "slide_window", None)
    stored_stride = getattr(config, "slide_stride", None)
    if options.window is not None:
        window = _pair(options.window)
        stride_default = tuple(min(s, w) for s, w in zip(DEFAULT_STRIDE, window, strict=True))
    elif stored is not None:
        window, stride_default = _pair(stored), _pair(stored_stride or stored)
    else:
        window, stride_default = DEFAULT_WINDOW, DEFAULT_STRIDE
    stride = _pair(options.stride) if options.stride is not None else stride_default
    if stride[0] > window[0] or stride[1] > window[1]:
        raise FewshotError("--stride", f"{stride} > window {window} leaves gaps")
    return window, (int(stride[0]), int(stride[1]))


def window_boxes(
    height: int, width: int, *, window: int | tuple[int, int], stride: int | tuple[int, int]
) -> list[tuple[int, int]]:
    """Top-left corners of mmsegmentation's sliding windows over an image.

    Windows start every ``stride`` pixels; the last one in each direction is shifted back so
    it ends on the border, and an image smaller than the window is one window
    (``EncoderDecoder.slide_inference``).

    Args:
        height: image height, pixels.
        width: image width, pixels.
        window: the window's side, or (height, width), pixels.
        stride: the step between windows, a side or (height, width), pixels.

    Returns:
        (top, left) per window; each window is ``min(win_h, height) x min(win_w, width)``.
    """
    (win_h, win_w), (step_h, step_w) = _pair(window), _pair(stride)
    rows = max(height - win_h + step_h - 1, 0) // step_h + 1
    cols = max(width - win_w + step_w - 1, 0) // step_w + 1
    boxes = []
    for r in range(rows):
        for c in range(cols):
            bottom, right = min(r * step_h + win_h, height), min(c * step_w + win_w, width)
            boxes.append((max(bottom - win_h, 0), max(right - win_w, 0)))
    return boxes


class Predictor:
    """Runs a model on RGB images and gives class probabilities.

    Args:
        model: a Segmenter (``model.config.mean`` / ``std`` give the normalisation).
        options: see :class:`InferenceOptions`.
    """

    def __init__(self, model: torch.nn.Module, options: InferenceOptions | None = None) -> None:
        self.options = options or InferenceOptions()
        self.options.check()
        self.device = select_device(self.options.device)
        self.model = model.to(self.device).eval()
        config = getattr(model, "config", None)
        mean = getattr(config, "mean", (0.5, 0.5, 0.5))
        std = getattr(config, "std", (0.5, 0.5, 0.5))
        # Normalisation folded into one multiply-add on uint8 input: x * a + b.
        self._scale = (1.0 / (255.0 * torch.tensor(std, dtype=torch.float32))).view(1, 3, 1, 1)
        self._shift = (-torch.tensor(mean) / torch.tensor(std)).float().view(1, 3, 1, 1)
        self._scale, self._shift = self._scale.to(self.device), self._shift.to(self.device)
        half = self.options.half
        self.half = (self.device.type == "cuda") if half is None else bool(half)
        self.window, self.stride = slide_settings(self.options, config)

    # ---------------------------------------------------------------- single steps

    def prepare(self, rgb: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 RGB -> (3, H', W') uint8 tensor, resized to ``scale`` if set.

        Runs in reader threads; normalisation happens on the device in :meth:`logits`.
        """
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
        if self.options.scale is not None and (rgb.shape[1], rgb.shape[0]) != self.options.scale:
            rgb = cv2.resize(rgb, self.options.scale, interpolation=cv2.INTER_LINEAR)
        return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if not self.half:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.float16)

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        with self._autocast():
            return self.model(x).float()

    def _normalise(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) uint8 (any device) -> normalised float32 on the device."""
        return images.to(self.device, non_blocking=True).float() * self._scale + self._shift

    @staticmethod
    def _resize(logits: torch.Tensor, size: tuple[int, int] | None) -> torch.Tensor:
        if size is not None and tuple(logits.shape[2:]) != tuple(size):
            logits = F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
        return logits

    @torch.inference_mode()
    def logits(self, images: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
        """Logits of a batch of same-sized prepared images.

        Args:
            images: (B, 3, H', W') uint8 from :meth:`prepare` (any device).
            size: (height, width) to resize the logits to (the original image size when
                ``scale`` resized it); None keeps (H', W').

        Returns:
            (B, C, height, width) float32 logits on the device.
        """
        x = self._normalise(images)
        out = self._forward(x) if self.options.mode == "whole" else self._slide(x)
        return self._resize(out, size)

    @torch.inference_mode()
    def logits_and_embeddings(
        self, images: torch.Tensor, size: tuple[int, int] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`logits` and the model's (B, D) image embeddings from the same forward pass.

        ``Segmenter.forward_with_embedding``; whole-image mode only: a sliding window has one
        embedding per window.
        """
        if self.options.mode != "whole":
            raise FewshotError("--mode", "image embeddings need whole-image inference")
        with self._autocast():
            out, embedding = self._segmenter.forward_with_embedding(self._normalise(images))
        return self._resize(out.float(), size), embedding.float()

    @torch.inference_mode()
    def selection_outputs(
        self, images: torch.Tensor, size: tuple[int, int] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`logits_and_embeddings` and BADGE's gradient embeddings, from one pass.

        ``Segmenter.forward_for_selection``; whole-image mode only. Returns (B, C, H, W)
        logits, (B, D) embeddings and (B, C * d_decoder) float32 gradient embeddings.
        """
        if self.options.mode != "whole":
            raise FewshotError("--mode", "image embeddings need whole-image inference")
        with self._autocast():
            model = self._segmenter
            out, embedding, gradients = model.forward_for_selection(self._normalise(images))
        return self._resize(out.float(), size), embedding.float(), gradients.float()

    @property
    def _segmenter(self) -> Segmenter:
        """The model as a Segmenter: the embeddings are its own methods."""
        return cast("Segmenter", self.model)

    @torch.inference_mode()
    def embeddings(self, images: torch.Tensor) -> torch.Tensor:
        """(B, D) image embeddings from the encoder alone (``Segmenter.embed``)."""
        with self._autocast():
            return self._segmenter.embed(self._normalise(images)).float()

    def _slide(self, x: torch.Tensor) -> torch.Tensor:
        """Mmsegmentation's slide inference: logits averaged over overlapping windows."""
        batch, _, height, width = x.shape
        boxes = window_boxes(height, width, window=self.window, stride=self.stride)
        win_h, win_w = min(self.window[0], height), min(self.window[1], width)
        total: torch.Tensor | None = None
        count = torch.zeros((1, 1, height, width), device=x.device)
        crops = [(b, top, left) for b in range(batch) for top, left in boxes]
        for start in range(0, len(crops), self.options.batch):
            chunk = crops[start : start + self.options.batch]
            tiles = torch.stack([x[b, :, y : y + win_h, z : z + win_w] for b, y, z in chunk])
            out = self._forward(tiles)
            if total is None:
                total = torch.zeros((batch, out.shape[1], height, width), device=x.device)
            for (b, y, z), tile in zip(chunk, out, strict=True):
                total[b, :, y : y + win_h, z : z + win_w] += tile
        for y, z in boxes:
            count[:, :, y : y + win_h, z : z + win_w] += 1
        assert total is not None
        return total / count

    def probabilities(
        self,
        images: torch.Tensor,
        size: tuple[int, int] | None = None,
        guides: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Softmax of :meth:`logits`: (B, C, height, width) float32 on the device.

        With ``refine`` set, guided-filtered (:meth:`GuidedRefinement.apply`) by ``guides``:
        (B, 3, height, width) uint8, the images as stored when ``scale`` resized them
        (:meth:`stream` passes them); None guides by ``images`` resized to ``size``.
        """
        probs = torch.softmax(self.logits(images, size), dim=1)
        refine = self.options.refine
        if refine is None:
            return probs
        if guides is None:
            guides = self._resize(images.float(), size).round().clamp(0, 255).to(torch.uint8)
        patch = int(getattr(self.model, "patch_size", (16, 16))[1])
        return refine.apply(probs, guides, patch=patch, input_width=images.shape[3])

    # ---------------------------------------------------------------- streams

    def stream(
        self,
        items: Iterable[T],
        read: Callable[[T], np.ndarray],
        workers: int = 2,
    ) -> Iterator[tuple[T, torch.Tensor]]:
        """Probabilities of a stream of images, in order, batching same-sized neighbours.

        Args:
            items: anything ``read`` turns into an (H, W, 3) uint8 RGB image (paths, ...).
            read: the reader, run in ``workers`` threads ahead of the model.
            workers: reader threads.

        Yields:
            (item, (C, H, W) float32 probabilities on the device at the image's own size).
        """
        batch = self.options.batch if self.options.mode == "whole" else 1

        refine = self.options.refine is not None

        def load(item: T) -> tuple[T, torch.Tensor, tuple[int, int], torch.Tensor | None]:
            rgb = read(item)
            # The refinement's guide: the image as stored, at the probabilities' size.
            guide = (
                torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))) if refine else None
            )
            return item, self.prepare(rgb), (rgb.shape[0], rgb.shape[1]), guide

        pending: list[tuple[T, torch.Tensor, tuple[int, int], torch.Tensor | None]] = []

        def flush() -> Iterator[tuple[T, torch.Tensor]]:
            guides = torch.stack([p[3] for p in pending]) if refine else None  # type: ignore[misc]
            probs = self.probabilities(torch.stack([p[1] for p in pending]), pending[0][2], guides)
            for (item, _, _, _), p in zip(pending, probs, strict=True):
                yield item, p
            pending.clear()

        for loaded in prefetch(load, items, workers=workers):
            if pending and (loaded[2] != pending[0][2] or loaded[1].shape != pending[0][1].shape):
                yield from flush()
            pending.append(loaded)
            if len(pending) == batch:
                yield from flush()
        if pending:
            yield from flush()


def prefetch(
    function: Callable[[T], R], items: Iterable[T], *, workers: int = 2, depth: int | None = None
) -> Iterator[R]:
    """``map(function, items)`` in ``workers`` threads, in order, at most ``depth`` ahead.

    Bounded look-ahead keeps memory flat on long streams (a test set never sits in memory).
    With ``workers`` 0 it is a plain in-thread ``map``.
    """
    if workers <= 0:
        yield from map(function, items)
        return
    depth = depth or 2 * workers
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        queue: collections.deque[concurrent.futures.Future[R]] = collections.deque()
        try:
            for item in items:
                queue.append(pool.submit(function, item))
                if len(queue) >= depth:
                    yield queue.popleft().result()
            while queue:
                yield queue.popleft().result()
        finally:
            # Stopped early (an error, a signal): work not started is dropped, so nothing
            # is written into an output being discarded after the running items.
            for future in queue:
                future.cancel()
