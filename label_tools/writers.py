"""Writers of polygon annotations: CVAT for images 1.1 XML and LabelMe JSON.

The counterparts of :func:`label_tools.cvat.read_cvat_xml` and
:func:`label_tools.labelme.read_labelme`: what these write, those read back to the same
class masks (tests/test_preannotate.py round-trips them). ``fewshot select`` writes its
pre-annotations with them.

A polygon is anything with a ``class_index`` (an ontology class, or 255 for "no class":
written with the label ``ignore``, which the readers paint as 255), ``points`` ((N, 2) x, y
vertices in pixels, integer coordinates at pixel *corners*, as CVAT and LabelMe use them)
and a ``z_order`` (drawn by ascending z_order, later wins).
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fewshot_seg.core.atomic import atomic_path, atomic_write_text
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology
from label_tools.names import IGNORE_NAME

#: The labelme release whose JSON keys :func:`write_labelme_json` writes.
LABELME_VERSION = "5.5.0"


class ClassPolygon(Protocol):
    """What the writers need of a polygon (``fewshot_seg.select.preannotate.Polygon``)."""

    @property
    def class_index(self) -> int:
        """Ontology class index, or 255 (IGNORE_INDEX) for a region of no class."""

    @property
    def points(self) -> np.ndarray:
        """(N, 2) float x, y vertices in pixels, corner convention, N >= 3."""

    @property
    def z_order(self) -> int:
        """Drawing order: ascending, later wins."""


@dataclass(frozen=True)
class PreannotatedImage:
    """One image of a CVAT XML.

    Attributes:
        name: the image file name as the labeller uploads it to CVAT (``frame_0001.png``).
        width: image width in pixels.
        height: image height in pixels.
        polygons: its annotations, in drawing order.
    """

    name: str
    width: int
    height: int
    polygons: Sequence[ClassPolygon] = field(default_factory=tuple)


def label_name(class_index: int, ontology: Ontology) -> str:
    """The label a polygon carries: the ontology's class name, ``ignore`` for 255."""
    return IGNORE_NAME if class_index == IGNORE_INDEX else ontology.classes[class_index]


def _points_text(points: np.ndarray) -> str:
    """CVAT's ``"x1,y1;x2,y2;..."`` (vertices are on a quarter-pixel grid: 2 decimals exact)."""
    return ";".join(f"{x:.2f},{y:.2f}" for x, y in np.asarray(points, dtype=np.float64))


def _hex(colour: np.ndarray) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(v) for v in colour))


def cvat_labels(ontology: Ontology, *, ignore: bool = True) -> list[dict[str, Any]]:
    """The labels of a CVAT task for these annotations.

    As CVAT's label constructor takes them in its "Raw" tab (a JSON list): every ontology
    class with its colour, then ``ignore`` (for the polygons of regions of no class) unless
    ``ignore`` is false. (``color`` is CVAT's key.)
    """
    entries = [(name, _hex(c)) for name, c in zip(ontology.classes, ontology.colors, strict=True)]
    if ignore:
        entries.append((IGNORE_NAME, "#000000"))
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
    ``ignore`` when some polygon marks a region of no class.

    Args:
        path: the XML file to write.
        images: one entry per image, in task order.
        ontology: gives the label names and colours.
    """
    tree = cvat_xml_tree(images, ontology)
    with atomic_path(path) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)


def labelme_document(
    image_name: str,
    *,
    width: int,
    height: int,
    polygons: Sequence[ClassPolygon],
    ontology: Ontology,
) -> dict[str, Any]:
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
    *,
    width: int,
    height: int,
    polygons: Sequence[ClassPolygon],
    ontology: Ontology,
) -> None:
    """Write one LabelMe JSON (labelme 5.x keys) for one image, atomically.

    Args:
        path: the JSON file (``<image stem>.json`` beside the image is what labelme opens).
        image_name: the image's path relative to the JSON's folder (``imagePath``).
        width: image width in pixels.
        height: image height in pixels.
        polygons: its annotations.
        ontology: gives the label names.
    """
    document = labelme_document(
        image_name, width=width, height=height, polygons=polygons, ontology=ontology
    )
    atomic_write_text(path, json.dumps(document, indent=2) + "\n")
