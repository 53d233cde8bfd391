"""Benchmark: reading CVAT and COCO exports into class-index canvases, against pycocotools.

1,000 generated CVAT shapes (polygons + mask RLEs) and 1,000 COCO annotations (polygons +
compressed RLEs), as a ratio to pycocotools decoding the same shapes into full-image masks in
the same run.

The reference is pycocotools' bare decode of every shape into a full-image mask; the readers
add XML / JSON parsing, CVAT's row-major RLE, checking COCO's counts, label lookup, counting
and painting by z-order, but paint each shape's runs only over the columns it spans
(``label_tools.raster.paint_runs``) instead of decoding the whole image. A ratio under 1
means reading an export costs less than decoding its shapes with pycocotools.

    python benchmarks/bench_ingest.py [--shapes 1000] [--repeats 3]

The last printed line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_api

from fewshot_seg.core.ontology import load_ontology
from label_tools import load_class_map, read_coco, read_cvat_xml

HEIGHT, WIDTH = 480, 640
PER_IMAGE = 20
ONTOLOGY = load_ontology("offroad6")
#: The label names the generated exports use: the ontology's own class names.
CLASSES = ONTOLOGY.classes


def star_polygon(rng: np.random.Generator) -> np.ndarray:
    """(12, 2) float vertices of a random star-shaped blob, partly past the border at times."""
    centre = rng.uniform([-20, -20], [WIDTH + 20, HEIGHT + 20])
    angles = np.sort(rng.uniform(0, 2 * np.pi, 12))
    radii = rng.uniform(10, 80, 12)
    return centre + np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


def cvat_rle(box: np.ndarray) -> str:
    flat = box.ravel().astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    runs = np.diff(np.concatenate([[0], change, [flat.size]]))
    if flat[0]:
        runs = np.concatenate([[0], runs])
    return ", ".join(str(v) for v in runs)


def generate(shapes: int, folder: Path, seed: int = 0):
    """Write annotations.xml and coco.json with ``shapes`` shapes each.

    Half are polygons, half masks (CVAT ``<mask>`` RLE / COCO compressed RLE of the same
    pixels).
    """
    rng = np.random.default_rng(seed)
    images = max(1, shapes // PER_IMAGE)
    xml = ['<?xml version="1.0" encoding="utf-8"?>\n<annotations><version>1.1</version>']
    coco = {"images": [], "annotations": [], "categories": []}
    coco["categories"] = [{"id": i + 1, "name": n} for i, n in enumerate(CLASSES)]
    reference = []  # what pycocotools decodes: (kind, data)
    for i in range(images):
        xml.append(f'<image id="{i}" name="img_{i:04d}.jpg" width="{WIDTH}" height="{HEIGHT}">')
        coco["images"].append(
            {"id": i, "file_name": f"img_{i:04d}.jpg", "width": WIDTH, "height": HEIGHT}
        )
        for k in range(PER_IMAGE):
            label = int(rng.integers(0, len(CLASSES)))
            poly = star_polygon(rng)
            flat = poly.ravel().tolist()
            z = int(rng.integers(0, 3))
            annotation = {"id": len(coco["annotations"]), "image_id": i, "category_id": label + 1}
            if k % 2 == 0:
                points = ";".join(f"{x:.2f},{y:.2f}" for x, y in poly)
                xml.append(f'<polygon label="{CLASSES[label]}" points="{points}" z_order="{z}"/>')
                annotation["segmentation"] = [[round(v, 2) for v in flat]]
                reference += [("poly", [annotation["segmentation"][0]])] * 2
            else:
                full = mask_api.decode(mask_api.frPyObjects([flat], HEIGHT, WIDTH))[:, :, 0]
                ys, xs = np.nonzero(full)
                if ys.size == 0:
                    full[0, 0], ys, xs = 1, np.array([0]), np.array([0])
                top, left = int(ys.min()), int(xs.min())
                box = full[top : ys.max() + 1, left : xs.max() + 1]
                xml.append(
                    f'<mask label="{CLASSES[label]}" rle="{cvat_rle(box)}" left="{left}" '
                    f'top="{top}" width="{box.shape[1]}" height="{box.shape[0]}" z_order="{z}"/>'
                )
                rle = mask_api.encode(np.asfortranarray(full))
                annotation["segmentation"] = {
                    "size": [HEIGHT, WIDTH],
                    "counts": rle["counts"].decode("ascii"),
                }
                reference += [("rle", rle)] * 2
            coco["annotations"].append(annotation)
        xml.append("</image>")
    xml.append("</annotations>")
    (folder / "annotations.xml").write_text("".join(xml))
    (folder / "coco.json").write_text(json.dumps(coco))
    return reference, images


def run_readers(folder: Path, classes) -> float:
    start = time.perf_counter()
    for _, canvas in read_cvat_xml(folder / "annotations.xml", classes):
        assert canvas.shape == (HEIGHT, WIDTH)
    for _, canvas in read_coco(folder / "coco.json", classes):
        assert canvas.shape == (HEIGHT, WIDTH)
    return time.perf_counter() - start


def run_reference(reference) -> float:
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for kind, data in reference:
            if kind == "poly":
                mask = mask_api.decode(mask_api.frPyObjects(data, HEIGHT, WIDTH))
            else:
                mask = mask_api.decode(data)
            assert mask.shape[:2] == (HEIGHT, WIDTH)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", type=int, default=1000, help="shapes per export")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    classes = load_class_map(ONTOLOGY)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        reference, images = generate(args.shapes, folder)
        ours, ref = [], []
        for repeat in range(args.repeats):
            order = [run_readers, run_reference] if repeat % 2 else [run_reference, run_readers]
            for fn in order:
                if fn is run_readers:
                    ours.append(run_readers(folder, classes))
                else:
                    ref.append(run_reference(reference))
    ours_s, ref_s = statistics.median(ours), statistics.median(ref)
    shapes = 2 * images * PER_IMAGE
    print(f"readers: {ours_s:.3f} s, pycocotools decode: {ref_s:.3f} s for {shapes} shapes")
    print(
        json.dumps(
            {
                "name": "ingest",
                "shapes": shapes,
                "images": 2 * images,
                "size": f"{WIDTH}x{HEIGHT}",
                "readers_s": round(ours_s, 3),
                "reference_s": round(ref_s, 3),
                "shapes_per_s": round(shapes / ours_s, 1),
                "ratio": round(ours_s / ref_s, 3),
            }
        )
    )


if __name__ == "__main__":
    main()
