"""COCO instance / stuff segmentation JSON.

``segmentation`` is either polygons (a list of rings ``[x0, y0, x1, y1, ...]`` whose union is
the object; a 4-number ring is a 2-point polygon, not a box) or RLE with uncompressed
(``counts`` a list, column-major, zeros first) or compressed (``counts`` a string) counts.
Polygons are rasterised by pycocotools itself, so they equal pycocotools by construction; RLE
counts are checked and painted run by run (:func:`label_tools.raster.paint_runs`), which
equals pycocotools' decode (tested) without decoding the whole image. Annotations without a
segmentation fall back to their ``bbox`` (x, y, w, h). Annotations are painted in file order
(later wins): COCO has no z-order. Only categories that annotations use need a class.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

from fewshot_seg.core.errors import FewshotError
from label_tools import raster
from label_tools.archive import open_export
from label_tools.names import ClassMap
from label_tools.raster import compressed_counts
from label_tools.report import ReadReport

__all__ = ["compressed_counts", "read_coco", "read_json", "segmentation_mask", "segmentation_rle"]


def read_json(path: str | os.PathLike[str], handle: IO[bytes] | None = None) -> Any:
    """Parse a JSON file, or an open ``handle`` to it (``path`` naming it in errors).

    A missing or malformed file is a :class:`FewshotError`.
    """
    try:
        if handle is not None:
            return json.load(handle)
        with open(path, "rb") as file:
            return json.load(file)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FewshotError(path, f"malformed JSON: {exc}") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise FewshotError(path, f"cannot read: {exc}") from None


def segmentation_mask(segmentation: Any, height: int, width: int) -> np.ndarray:
    """Decode one COCO ``segmentation`` into an (height, width) bool mask, as pycocotools does.

    Raises:
        ValueError: a segmentation that is neither polygons nor RLE of this image's size.
    """
    mask = np.zeros((height, width), dtype=np.uint8)
    raster.paint_rle(mask, segmentation_rle(segmentation, height, width), 1)
    return mask.view(bool)


def segmentation_rle(segmentation: Any, height: int, width: int) -> dict | None:
    """One COCO ``segmentation`` as an RLE object (None: covers nothing).

    pycocotools' own for polygons; for RLE segmentations ``{"size", "counts"}`` with the counts
    checked and parsed into an int64 array (painted by :func:`label_tools.raster.paint_rle`).

    Raises:
        ValueError: a segmentation that is neither polygons nor RLE of this image's size.
    """
    if isinstance(segmentation, list):
        rings = []
        for ring in segmentation:
            if not isinstance(ring, list) or not all(isinstance(v, int | float) for v in ring):
                raise ValueError("polygon rings must be lists of numbers")
            if len(ring) % 2:
                raise ValueError(f"polygon ring of odd length {len(ring)}")
            rings.append(np.asarray(ring, dtype=np.double))
        return raster.polygon_rle(rings, height, width)
    if isinstance(segmentation, dict) and "counts" in segmentation:
        size = segmentation.get("size")
        if list(size or []) != [height, width]:
            raise ValueError(f"RLE size {size} is not the image's [{height}, {width}]")
        counts = segmentation["counts"]
        if isinstance(counts, list):
            if not all(isinstance(v, int) and v >= 0 for v in counts):
                raise ValueError("uncompressed RLE counts must be non-negative integers")
            if sum(counts) != height * width:
                raise ValueError(f"RLE counts sum to {sum(counts)}, not {height * width}")
            return {"size": [height, width], "counts": np.asarray(counts, dtype=np.int64)}
        elif isinstance(counts, str | bytes):
            text = counts.encode("latin-1", "replace") if isinstance(counts, str) else counts
            # Checked before pycocotools sees them: its decoder writes one pixel per count
            # without a bound, so counts that do not sum to H*W must never reach it.
            runs = compressed_counts(text)
            if (runs < 0).any() or (runs >= 2**32).any() or int(runs.sum()) != height * width:
                raise ValueError(
                    f"RLE counts sum to {int(runs.sum())}, not {height}x{width}={height * width}"
                )
            return {"size": [height, width], "counts": runs}
        raise ValueError("RLE counts must be a list or a string")
    raise ValueError("segmentation must be a list of polygons or an RLE object")


def _pick_json(names: list[str]) -> list[str]:
    jsons = [n for n in names if n.lower().endswith(".json")]
    # CVAT's "COCO 1.0" zip: annotations/instances_default.json (+ person_keypoints_*).
    instances = [n for n in jsons if n.rsplit("/", 1)[-1].startswith("instances")]
    return instances if len(jsons) > 1 and instances else jsons


def read_coco(
    export: str | os.PathLike[str], classes: ClassMap, report: ReadReport | None = None
) -> Iterator[tuple[str, np.ndarray]]:
    """Read a COCO JSON export.

    Only the categories that annotations use need a class (through their name or the label
    map): exporters list every category of a project, used or not, as pycocotools and
    datumaro accept.

    Args:
        export: the JSON file, or a zip holding it (CVAT's COCO download, read in place).
        classes: category names -> class indices.
        report: counts annotations read (``polygon``, ``rle``, ``bbox``); an annotation of
            an unknown category or image, or with neither segmentation nor bbox, is an
            unknown element (see :class:`~label_tools.report.ReadReport`).

    Yields:
        (``file_name`` of the image, (H, W) uint8 class-index mask), one per image entry.

    Raises:
        FewshotError: malformed JSON or structure, unknown elements (without
            ``skip_unknown``), unknown label names of used categories (naming the file).
    """
    report = ReadReport() if report is None else report
    with open_export(export, _pick_json, "COCO JSON") as (handle, path):
        data = read_json(path, handle)
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise FewshotError(path, "not a COCO export (no 'images' list)")
    names: dict[Any, str] = {}
    for category in data.get("categories") or []:
        try:
            names[category["id"]] = str(category["name"])
        except (KeyError, TypeError):
            raise FewshotError(path, "categories need 'id' and 'name'") from None
    categories: dict[Any, int] = {}  # resolved when first used
    by_image: dict[Any, list[dict[str, Any]]] = {}
    for number, annotation in enumerate(data.get("annotations") or []):
        if not isinstance(annotation, dict) or "image_id" not in annotation:
            raise FewshotError(path, f"annotation {number} has no image_id")
        by_image.setdefault(annotation["image_id"], []).append(annotation)
    known = set()
    for image in data["images"]:
        try:
            image_id, name = image["id"], str(image["file_name"])
            height, width = int(image["height"]), int(image["width"])
        except (KeyError, TypeError, ValueError):
            raise FewshotError(path, "images need id, file_name, width and height") from None
        if height <= 0 or width <= 0:
            raise FewshotError(path, f"image {name}: size {width}x{height} is not positive")
        known.add(image_id)
        canvas = raster.blank_canvas(height, width)
        for annotation in by_image.get(image_id, []):
            where = f"image {name}: annotation {annotation.get('id')}"
            category = annotation.get("category_id")
            if category not in names:
                report.unknown(path, f"{where}: unknown category_id {category!r}", "category_id")
                continue
            if category not in categories:
                categories[category] = classes.index(names[category], path)
            try:
                segmentation = annotation.get("segmentation")
                if segmentation:
                    rle = segmentation_rle(segmentation, height, width)
                    kind = "polygon" if isinstance(segmentation, list) else "rle"
                elif annotation.get("bbox"):
                    x, y, w, h = (float(v) for v in annotation["bbox"])
                    corners = raster.rotated_box_polygon(x, y, x + w, y + h)
                    rle = raster.polygon_rle([corners], height, width)
                    kind = "bbox"
                else:
                    report.unknown(
                        path, f"{where}: annotation without segmentation or bbox", "no geometry"
                    )
                    continue
            except (ValueError, TypeError) as exc:
                raise FewshotError(path, f"{where}: {exc}") from None
            raster.paint_rle(canvas, rle, categories[category])
            report.read[kind] += 1
        yield name, canvas
    for image_id in sorted(set(by_image) - known, key=str):
        for annotation in by_image[image_id]:
            report.unknown(
                path,
                f"annotation {annotation.get('id')} of unknown image id {image_id!r}",
                "annotation of an unknown image",
            )
