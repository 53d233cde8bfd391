"""Readers (and polygon writers) for the exports of labelling tools.

Each reader turns an export into ``(image name, (H, W) uint8 class-index mask)`` pairs, 255
where nothing is labelled. One module per format (CVAT XML, CVAT mask zip, COCO, LabelMe,
Label Studio, mask PNGs); :func:`read_export` picks one by the format names of ``fewshot
ingest``. Every reader counts what it reads into a :class:`ReadReport`, and an element it
does not understand is an error or, with ``ReadReport.skip_unknown``, skipped and counted:
nothing is lost silently. :mod:`label_tools.writers` writes polygons as CVAT XML and LabelMe
JSON, which the readers read back.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np

from fewshot_seg.core.errors import FewshotError
from label_tools.coco import read_coco
from label_tools.cvat import read_cvat_xml
from label_tools.cvat_mask import read_cvat_mask_zip
from label_tools.label_studio import ImageSize, read_label_studio
from label_tools.labelme import read_labelme
from label_tools.masks import read_masks
from label_tools.names import ClassMap, load_class_map
from label_tools.report import ReadReport
from label_tools.writers import PreannotatedImage, write_cvat_xml, write_labelme_json

FORMATS = ("cvat-xml", "cvat-mask", "coco", "labelme", "label-studio", "masks")

__all__ = [
    "FORMATS",
    "ClassMap",
    "PreannotatedImage",
    "ReadReport",
    "load_class_map",
    "read_coco",
    "read_cvat_mask_zip",
    "read_cvat_xml",
    "read_export",
    "read_label_studio",
    "read_labelme",
    "read_masks",
    "write_cvat_xml",
    "write_labelme_json",
]


def read_export(
    fmt: str,
    export: str | os.PathLike[str],
    classes: ClassMap,
    *,
    stroke_width: float = 5.0,
    background: str = "ignore",
    colours: str | os.PathLike[str] | None = None,
    report: ReadReport | None = None,
    image_size: ImageSize | None = None,
) -> Iterator[tuple[str, np.ndarray]]:
    """Read an export of format ``fmt`` (one of :data:`FORMATS`).

    Args:
        fmt: the format name.
        export: the export file or folder.
        classes: label names -> class indices.
        stroke_width: line and point thickness in pixels (CVAT, LabelMe, Label Studio).
        background: for ``cvat-mask``: ``ignore`` or the class its background becomes.
        colours: for ``masks``: a colour table YAML (default: the ontology's colours).
        report: counts what was read, skipped and not written, and says whether unknown
            elements are skipped (default: a strict :class:`ReadReport`).
        image_size: for ``label-studio``: image path -> (height, width) of its file, for
            results without their image's size.

    Yields:
        (image name, (H, W) uint8 class-index mask, 255 = unlabelled).
    """
    if stroke_width <= 0:
        raise FewshotError("--stroke-width", "must be positive")
    report = ReadReport() if report is None else report
    if fmt == "cvat-xml":
        return read_cvat_xml(export, classes, stroke_width=stroke_width, report=report)
    if fmt == "cvat-mask":
        return read_cvat_mask_zip(export, classes, background=background, report=report)
    if fmt == "coco":
        return read_coco(export, classes, report)
    if fmt == "labelme":
        return read_labelme(export, classes, stroke_width=stroke_width, report=report)
    if fmt == "label-studio":
        return read_label_studio(
            export, classes, stroke_width=stroke_width, report=report, image_size=image_size
        )
    if fmt == "masks":
        return read_masks(export, classes, colours=colours, report=report)
    raise FewshotError(fmt, f"unknown format (known: {', '.join(FORMATS)})")
