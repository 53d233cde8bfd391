"""CVAT "Segmentation mask 1.1" zip exports (Pascal VOC layout).

```
export.zip
  labelmap.txt                    # "# label:color_rgb:parts:actions", then "name:r,g,b::"
  SegmentationClass/<name>.png    # RGB, one colour per label
  SegmentationObject/...          # instance colours (not used)
  ImageSets/Segmentation/default.txt
```

The zip is read in place, never extracted. An unlabelled pixel and a pixel of the
``background`` label have the same colour, so ``background`` becomes 255 by default or the
class given by ``background=``.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX, normalise_class_name
from label_tools.masks import lookup_codes
from label_tools.names import ClassMap
from label_tools.report import ReadReport

BACKGROUND = "background"


def parse_labelmap(text: str, where: str) -> dict[str, tuple[int, int, int]]:
    """``labelmap.txt`` -> {label name: (r, g, b)} in file order."""
    colours: dict[str, tuple[int, int, int]] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split(":")
        try:
            rgb = tuple(int(v) for v in fields[1].split(","))
        except (IndexError, ValueError):
            rgb = ()
        if len(fields) < 2 or len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
            raise FewshotError(where, f"line {number}: expected 'name:r,g,b::', got {line!r}")
        colours[fields[0]] = rgb
    if not colours:
        raise FewshotError(where, "no labels")
    return colours


def read_cvat_mask_zip(
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    background: str = "ignore",
    report: ReadReport | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a CVAT Segmentation mask 1.1 zip.

    Args:
        export: the zip file.
        classes: label names -> class indices.
        background: ``ignore`` (background pixels become 255) or an ontology class name.
        report: counts the PNGs read; a colour in no line of ``labelmap.txt`` is an unknown
            element (see :class:`~label_tools.report.ReadReport`).

    Yields:
        (image name without extension, relative to SegmentationClass/, (H, W) uint8
        class-index mask).

    Raises:
        FewshotError: not a zip, no labelmap.txt, undecodable PNGs, colours not in the label
            map (without ``skip_unknown``), unknown label names.
    """
    report = ReadReport() if report is None else report
    path = str(export)
    if not Path(path).is_file():
        raise FewshotError(path, "no such file")
    if normalise_class_name(background) == "ignore":
        background_value = IGNORE_INDEX
    else:
        try:
            background_value = classes.ontology.index(background)
        except FewshotError as exc:
            raise FewshotError("--background", exc.message) from None
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise FewshotError(path, f"not a readable zip: {exc}") from None
    with archive:
        names = archive.namelist()
        labelmap = [n for n in names if n.rsplit("/", 1)[-1] == "labelmap.txt"]
        if not labelmap:
            raise FewshotError(path, "no labelmap.txt (not a CVAT Segmentation mask export)")
        prefix = labelmap[0][: -len("labelmap.txt")]
        where = f"{path}:{labelmap[0]}"
        colours = parse_labelmap(archive.read(labelmap[0]).decode("utf-8", "replace"), where)
        # 24-bit colour code -> class index.
        lut = {}
        for name, (r, g, b) in colours.items():
            code = (r << 16) | (g << 8) | b
            is_background = normalise_class_name(name) == BACKGROUND
            lut[code] = background_value if is_background else classes.index(name, where)
        codes = np.array(sorted(lut), dtype=np.int64)
        values = np.array([lut[c] for c in codes], dtype=np.uint8)
        folder = f"{prefix}SegmentationClass/"
        pngs = sorted(n for n in names if n.startswith(folder) and n.lower().endswith(".png"))
        if not pngs:
            raise FewshotError(path, f"no {folder}*.png")
        for member in pngs:
            data = np.frombuffer(archive.read(member), dtype=np.uint8)
            bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
            if bgr is None:
                raise FewshotError(f"{path}:{member}", "not a readable PNG")
            code = (
                (bgr[..., 2].astype(np.int64) << 16)
                | (bgr[..., 1].astype(np.int64) << 8)
                | bgr[..., 0].astype(np.int64)
            )
            label = lookup_codes(
                code,
                codes,
                values,
                report=report,
                path=f"{path}:{member}",
                what="colour",
                table="labelmap.txt",
            )
            report.read["mask PNG"] += 1
            yield member[len(folder) : -len(".png")], label
