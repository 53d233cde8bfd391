"""What a reader read, skipped and left unwritten: the rule that nothing is lost silently.

Every reader counts each export element it reads, by kind (``polygon``, ``rectangle``,
``tag`` ...). An element it does not understand (an unknown shape kind or result type, a
region without a label, a colour that is in no table) is an error naming the element and
the image, unless ``skip_unknown`` is set: then it is skipped and counted under its kind.
Images the export lists but that get no label (a video frame where every track is outside,
a Label Studio task without an annotation) are counted too. ``fewshot ingest`` prints all of
it as one summary line.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field

from fewshot_seg.core.errors import FewshotError

SKIP_HINT = "--skip-unknown skips such elements and counts them"


def _listing(counts: Counter[str]) -> str:
    return ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()) if n) or "none"


@dataclass
class ReadReport:
    """Counts of one export's reading, and the policy for elements a reader does not know.

    Attributes:
        skip_unknown: skip (and count) unknown elements instead of raising.
        read: elements read, by kind.
        skipped: unknown elements skipped, by kind (only with ``skip_unknown``).
        unwritten: images of the export that get no label, by reason.
        subsets: yielded image name -> the subset it belongs to (CVAT project exports).
    """

    skip_unknown: bool = False
    read: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    unwritten: Counter[str] = field(default_factory=Counter)
    subsets: dict[str, str] = field(default_factory=dict)

    def unknown(self, path: str | os.PathLike[str], what: str, kind: str) -> None:
        """An element the reader does not understand: raise, or count it as skipped.

        Args:
            path: the export file (the error's path).
            what: the image and the element, e.g. ``"image a.jpg: unknown element
                <skeleton>"``.
            kind: the key it is counted under when skipped, e.g. ``"<skeleton>"``.

        Raises:
            FewshotError: unless ``skip_unknown``.
        """
        if not self.skip_unknown:
            raise FewshotError(path, f"{what} ({SKIP_HINT})")
        self.skipped[kind] += 1

    def summary(self) -> str:
        """``read: box 3, polygon 6; skipped: none`` (and what was not written, if any)."""
        text = f"read: {_listing(self.read)}; skipped: {_listing(self.skipped)}"
        if +self.unwritten:  # unary plus: only the positive counts
            text += f"; not written: {_listing(self.unwritten)}"
        return text
