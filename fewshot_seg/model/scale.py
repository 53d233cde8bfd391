"""The image sizes a checkpoint was trained and validated at (its document's ``scale``).

A module of its own, below both :mod:`fewshot_seg.model.io` (which reads and writes it)
and :mod:`fewshot_seg.model.segmenter` (whose ``scale`` attribute holds it), so neither
imports the other.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from fewshot_seg.core.errors import FewshotError

#: (width, height) in pixels.
Size = tuple[int, int]


@dataclass(frozen=True)
class CheckpointScale:
    """The image sizes a checkpoint's weights were trained and validated at (width, height).

    Attributes:
        train: the training config's ``augment.scale``: each image rescaled to fit it, aspect
            kept, times a random ratio (None: as stored).
        validation: ``validation.scale``: the validation images (by which ``best`` was
            chosen) resized to it (None: as stored). The inference default.
    """

    train: Size | None = None
    validation: Size | None = None

    @property
    def inference(self) -> Size | None:
        """The size inference resizes to by default: the validation one (None: as stored)."""
        return self.validation

    def to_dict(self) -> dict[str, list[int] | None]:
        """The document's ``scale`` mapping."""
        return {
            "train": list(self.train) if self.train else None,
            "validation": list(self.validation) if self.validation else None,
        }

    @classmethod
    def from_dict(cls, data: Any, where: str | os.PathLike[str]) -> CheckpointScale:
        """Read the document's ``scale`` mapping (checked: two positive integers or null)."""
        if not isinstance(data, dict) or set(data) - {"train", "validation"}:
            raise FewshotError(where, "scale: expected {train: [W, H] | null, validation: ...}")

        def size(key: str) -> Size | None:
            value = data.get(key)
            if value is None:
                return None
            if not (
                isinstance(value, list | tuple)
                and len(value) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)
            ):
                raise FewshotError(where, f"scale.{key}: expected [W, H] in pixels, got {value!r}")
            return int(value[0]), int(value[1])

        return cls(train=size("train"), validation=size("validation"))
