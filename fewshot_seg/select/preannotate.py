"""Pre-annotations from a model's prediction: confident regions as polygons for CVAT / LabelMe.

A labeller given pre-annotations only corrects and erases, so labels stay sparse and coarse.
The input is the class map of :func:`fewshot_seg.evaluate.predict.class_map` (255 below the
0.5 confidence rule); every 4-connected region of one class becomes one polygon, simplified,
small regions dropped.

Pixel convention. Polygon vertices are x, y in pixels with integer coordinates at pixel
*corners* (pixel (i, j) covers [j, j+1] x [i, i+1]), as CVAT, LabelMe and
:mod:`label_tools.raster` (pycocotools) use them. Contours are traced on the class mask
upsampled 2x, whose pixel centres map back to ``(x_up + 0.5) / 2``: an unsimplified outline
runs a quarter pixel inside the region's pixel edges, so the region's pixel centres are inside
it, all others outside, none on it, and rasterising it with the readers gives back the region
exactly (tested); simplification (``cv2.approxPolyDP``, ``epsilon_px`` in original pixels)
moves the outline by at most ``epsilon_px``.

Holes and z_order. CVAT / LabelMe polygons have no holes, so each polygon is the region's
outer outline, holes filled in; what lies in a hole is drawn over it by polygons of a higher
``z_order``. ``z_order`` is the region's nesting depth: 0 for regions inside no other region,
d + 1 for a region inside a region of depth d (a rock in grass comes back as a rock). Holes
that the model left unassigned (255) and that are at least ``min_area_px`` big cannot be
expressed as holes; with ``unsure_holes`` (the default) each becomes a polygon labelled
``ignore`` above its container, which ``fewshot ingest`` paints as unlabelled (the name
``ignore`` needs no ``--label-map``; a CVAT task needs a label of that name to import them).
Without them the container's class fills the hole: on the synthetic views of the tests
(simulated segmenter, about 6% of the pixels unassigned) that labelled 0.1-0.6% of the
covered pixels that the model left unassigned (exact outlines, no region dropped), mostly
the unsure bands between a region and the regions nested in it. Unassigned
pixels inside no polygon need no shape (the readers start at 255).

OpenCV rather than scikit-image. ``skimage.measure.find_contours`` (marching squares at 0.5)
with ``approximate_polygon`` traces the same outlines (rasterised back: the same pixels) but
has no border hierarchy, and ``benchmarks/bench_skimage.py`` measures it 1.7-2.9x slower
(exact outlines) and 8.6-8.9x slower (the default 1 px simplification) than ``findContours``
+ ``approxPolyDP`` on the same regions; the polygons are made for every frame ``fewshot
select`` picks.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from fewshot_seg.core.atomic import atomic_path, atomic_write_text
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology

#: Label name of the polygons that mark unassigned holes; ``fewshot ingest`` reads it as 255.
IGNORE_LABEL = "ignore"
#: The labelme release whose JSON keys :func:`write_labelme_json` writes.
LABELME_VERSION = "5.5.0"


@dataclass(frozen=True, eq=False)
class Polygon:
    """One confident region as a polygon.

    Attributes:
        class_index: ontology class index, or 255 for an unassigned hole (label ``ignore``).
        points: (N, 2) float32 x, y vertices in pixels, corner convention (module docstring),
            N >= 3, read-only.
        area_px: pixels of the connected region (4-connectivity) it outlines, holes
            excluded: what ``min_area_px`` is compared with.
        z_order: nesting depth; draw by ascending z_order (later wins).
    """

    class_index: int
    points: np.ndarray
    area_px: int
    z_order: int


@dataclass(frozen=True)
class PreannotatedImage:
    """One image of a CVAT XML.

    Attributes:
        name: the image file name as the labeller uploads it to CVAT (``frame_0001.png``).
        width, height: image size in pixels.
        polygons: its pre-annotations, in drawing order.
    """

    name: str
    width: int
    height: int
    polygons: Sequence[Polygon] = field(default_factory=tuple)


def _upsample2(mask: np.ndarray) -> np.ndarray:
    """(H, W) uint8 -> (2H, 2W), each pixel a 2x2 block."""
    return np.repeat(np.repeat(mask, 2, axis=0), 2, axis=1)


def _regions(mask: np.ndarray, min_area_px: int) -> list[tuple[int, np.ndarray]]:
    """(pixels, exact outline) of each 4-connected region of a (H, W) uint8 mask with at
    least ``min_area_px`` pixels; outlines are (N, 1, 2) int32 contours on the 2x grid.

    Regions are 4-connected so that nesting is consistent across classes: a 4-connected
    region lies wholly inside a hole of another region or wholly outside it. (With
    8-connected regions, where two classes cross diagonally in a 2x2 checkerboard each
    would enclose the other.) Each region is traced alone, in its bounding box padded by a
    pixel, as OpenCV's external border of the outline's hierarchy: what fills its holes
    are other regions, drawn above it.
    """
    count, components, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    found = []
    for k in np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= max(min_area_px, 1)):
        if k == 0:
            continue  # the background of the mask
        x, y, w, h, pixels = (int(v) for v in stats[k])
        crop = np.pad((components[y : y + h, x : x + w] == k).view(np.uint8), 1)
        contours, _ = cv2.findContours(
            _upsample2(crop),
            cv2.RETR_EXTERNAL,
            cv2.CHAIN_APPROX_SIMPLE,
            offset=(2 * x - 2, 2 * y - 2),
        )
        # One region, one external border (a 4-connected set is 8-connected too).
        found.append((pixels, max(contours, key=len)))
    return found


def confident_polygons(
    classes: np.ndarray,
    num_classes: int,
    epsilon_px: float = 1.0,
    min_area_px: int = 64,
    unsure_holes: bool = True,
) -> list[Polygon]:
    """Polygons of the confident regions of a class map.

    Args:
        classes: (H, W) uint8 class indices, 255 below the confidence rule.
        num_classes: classes of the ontology; other values than 0..C-1 and 255 are an error.
        epsilon_px: simplification tolerance of ``cv2.approxPolyDP``, in pixels (0: exact).
        min_area_px: regions of fewer pixels are dropped (and so are unassigned holes).
        unsure_holes: mark unassigned holes in a region with ``ignore`` polygons (255).

    Returns:
        Polygons sorted by ascending z_order, larger outlines first within one z_order.

    Raises:
        ValueError: ``classes`` is not 2-D uint8 or holds values outside the ontology.
    """
    classes = np.asarray(classes)
    if classes.ndim != 2 or classes.dtype != np.uint8:
        raise ValueError(f"classes must be (H, W) uint8, got {classes.shape} {classes.dtype}")
    if epsilon_px < 0 or min_area_px < 0:
        raise ValueError("epsilon_px and min_area_px must be >= 0")
    counts = np.bincount(classes.ravel(), minlength=256)
    if counts[num_classes:IGNORE_INDEX].any():
        raise ValueError(f"class map holds values >= {num_classes} other than {IGNORE_INDEX}")
    values = [int(v) for v in np.flatnonzero(counts[:num_classes])]
    if unsure_holes and counts[IGNORE_INDEX]:
        values.append(IGNORE_INDEX)
    # (filled outline area, value, region pixels, exact outline) of every kept region.
    regions: list[tuple[float, int, int, np.ndarray]] = []
    for value in values:
        for pixels, contour in _regions((classes == value).view(np.uint8), min_area_px):
            regions.append((cv2.contourArea(contour), value, pixels, contour))
    # Painter's order: an outline inside another is strictly smaller, so drawing larger
    # outlines first and reading the depth already painted under a region gives its depth.
    regions.sort(key=lambda r: -r[0])
    depth = np.full((2 * classes.shape[0], 2 * classes.shape[1]), -1, dtype=np.int32)
    polygons: list[Polygon] = []
    for _, value, pixels, contour in regions:
        x_up, y_up = contour[0, 0]
        z = int(depth[y_up, x_up]) + 1
        if value == IGNORE_INDEX and z == 0:
            continue  # unassigned and inside no polygon: already 255 on the reader's canvas
        cv2.drawContours(depth, [contour], 0, z, thickness=-1)
        simple = cv2.approxPolyDP(contour, 2.0 * epsilon_px, True) if epsilon_px else contour
        if len(simple) < 3:
            continue
        points = ((simple.reshape(-1, 2).astype(np.float32) + 0.5) / 2.0).astype(np.float32)
        points.setflags(write=False)
        polygons.append(Polygon(value, points, pixels, z))
    polygons.sort(key=lambda p: p.z_order)  # stable: larger outlines first within a level
    return polygons


def label_name(class_index: int, ontology: Ontology) -> str:
    """The label a polygon carries: the ontology's class name, ``ignore`` for 255."""
    return IGNORE_LABEL if class_index == IGNORE_INDEX else ontology.classes[class_index]


def _points_text(points: np.ndarray) -> str:
    """CVAT's ``"x1,y1;x2,y2;..."`` (vertices are on a quarter-pixel grid: 2 decimals exact)."""
    return ";".join(f"{x:.2f},{y:.2f}" for x, y in np.asarray(points, dtype=np.float64))


def _hex(color: np.ndarray) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(v) for v in color))


def cvat_labels(ontology: Ontology, ignore: bool = True) -> list[dict]:
    """The labels of a CVAT task for these pre-annotations, as CVAT's label constructor
    takes them in its "Raw" tab (a JSON list): every ontology class with its colour, then
    ``ignore`` (for the polygons of unassigned holes) unless ``ignore`` is false.
    """
    entries = [(name, _hex(c)) for name, c in zip(ontology.classes, ontology.colors, strict=True)]
    if ignore:
        entries.append((IGNORE_LABEL, "#000000"))
    return [{"name": n, "color": c, "type": "polygon", "attributes": []} for n, c in entries]


def cvat_xml_tree(images: Sequence[PreannotatedImage], ontology: Ontology) -> ET.ElementTree:
    """The CVAT for images 1.1 document of :func:`write_cvat_xml`."""
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    task = ET.SubElement(ET.SubElement(root, "meta"), "task")
    ET.SubElement(task, "name").text = "fewshot select pre-annotations"
    ET.SubElement(task, "size").text = str(len(images))
    ET.SubElement(task, "mode").text = "annotation"
    ET.SubElement(task, "overlap").text = "0"
    ET.SubElement(task, "start_frame").text = "0"
    ET.SubElement(task, "stop_frame").text = str(max(len(images) - 1, 0))
    labels = ET.SubElement(task, "labels")
    uses_ignore = any(p.class_index == IGNORE_INDEX for im in images for p in im.polygons)
    for entry in cvat_labels(ontology, ignore=uses_ignore):
        label = ET.SubElement(labels, "label")
        for key in ("name", "color", "type"):
            ET.SubElement(label, key).text = entry[key]
        ET.SubElement(label, "attributes")
    for number, image in enumerate(images):
        element = ET.SubElement(
            root,
            "image",
            id=str(number),
            name=image.name,
            width=str(int(image.width)),
            height=str(int(image.height)),
        )
        for polygon in sorted(image.polygons, key=lambda p: p.z_order):
            ET.SubElement(
                element,
                "polygon",
                label=label_name(polygon.class_index, ontology),
                occluded="0",
                source="auto",
                points=_points_text(polygon.points),
                z_order=str(int(polygon.z_order)),
            )
    ET.indent(root)
    return ET.ElementTree(root)


def write_cvat_xml(
    path: str | os.PathLike[str], images: Sequence[PreannotatedImage], ontology: Ontology
) -> None:
    """Write one CVAT for images 1.1 ``annotations.xml`` (atomically).

    Import it into a CVAT task holding these images with "Upload annotations", format
    "CVAT 1.1". Every ontology class is a label (its colour from the ontology), plus
    ``ignore`` when some polygon marks an unassigned hole.

    Args:
        path: the XML file to write.
        images: one entry per image, in task order.
        ontology: gives the label names and colours.
    """
    tree = cvat_xml_tree(images, ontology)
    with atomic_path(path) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)


def labelme_document(
    image_name: str, width: int, height: int, polygons: Sequence[Polygon], ontology: Ontology
) -> dict:
    """The labelme 5.x document of :func:`write_labelme_json`."""
    shapes = [
        {
            "label": label_name(p.class_index, ontology),
            "points": np.asarray(p.points, dtype=np.float64).tolist(),
            "group_id": None,
            "description": "",
            "shape_type": "polygon",
            "flags": {},
        }
        # labelme paints later shapes over earlier ones: ascending z_order.
        for p in sorted(polygons, key=lambda p: p.z_order)
    ]
    return {
        "version": LABELME_VERSION,
        "flags": {},
        "shapes": shapes,
        "imagePath": image_name,
        "imageData": None,
        "imageHeight": int(height),
        "imageWidth": int(width),
    }


def write_labelme_json(
    path: str | os.PathLike[str],
    image_name: str,
    width: int,
    height: int,
    polygons: Sequence[Polygon],
    ontology: Ontology,
) -> None:
    """Write one LabelMe JSON (labelme 5.x keys) for one image, atomically.

    Args:
        path: the JSON file (``<image stem>.json`` beside the image is what labelme opens).
        image_name: the image's path relative to the JSON's folder (``imagePath``).
        width, height: image size in pixels.
        polygons: its pre-annotations.
        ontology: gives the label names.
    """
    document = labelme_document(image_name, width, height, polygons, ontology)
    atomic_write_text(path, json.dumps(document, indent=2) + "\n")
