"""Exports downloaded as zips, read in place.

CVAT's "CVAT for images 1.1" and "COCO 1.0" downloads: the member is streamed from the archive,
nothing is extracted.
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from fewshot_seg.core.errors import FewshotError


@contextlib.contextmanager
def open_export(
    export: str | os.PathLike[str], pick: Callable[[list[str]], list[str]], what: str
) -> Iterator[tuple[IO[bytes], str]]:
    """Open an export file, or the one member of a zip that ``pick`` selects.

    Args:
        export: a plain file or a zip.
        pick: from the zip's member names, the candidates (exactly one must remain).
        what: the member wanted, for the error message.

    Yields:
        (binary file object, the name to put in errors: ``zip:member`` or the path).

    Raises:
        FewshotError: no such file; a zip with no or several candidates.
    """
    path = Path(export)
    if not path.is_file():
        raise FewshotError(path, "no such file")
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as handle:
            yield handle, str(path)
        return
    with zipfile.ZipFile(path) as archive:
        names = [n for n in archive.namelist() if not n.endswith("/")]
        chosen = pick(names)
        if len(chosen) != 1:
            found = f"several: {', '.join(chosen[:4])}" if chosen else "none"
            raise FewshotError(path, f"zip should hold one {what}, found {found}")
        with archive.open(chosen[0]) as handle:
            yield handle, f"{path}:{chosen[0]}"
