"""Writing a selection: the picked images, their pre-annotations, the tables and the preview."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pandas as pd

from fewshot_seg.core.figures import SWATCH, class_swatches, legend_strip
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology
from fewshot_seg.formats.selection_folder import write_selection_csv
from fewshot_seg.select.frames import FrameSource
from fewshot_seg.select.ranking import SelectConfig

if TYPE_CHECKING:
    from fewshot_seg.evaluate.inference import Predictor
    from fewshot_seg.select.preannotate import Polygon

THUMB_WIDTH = 256  # preview thumbnail width (pixels)
CAPTION_HEIGHT = 40  # two text lines under each thumbnail (pixels)
MAX_COLUMNS = 5


def contact_sheet(
    images: Sequence[np.ndarray],
    captions: Sequence[tuple[str, str]],
    outlines: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]] | None = None,
) -> np.ndarray:
    """A grid of thumbnails with two caption lines under each.

    Args:
        images: (H, W, 3) uint8 RGB images, any sizes.
        captions: (first line, second line) per image.
        outlines: per image, (points (N, 2) float x, y in image pixels, RGB colour (3,) uint8)
            polygons drawn over the thumbnail (the pre-annotations).

    Returns:
        (H', W', 3) uint8 RGB sheet.
    """
    columns = max(1, min(MAX_COLUMNS, len(images)))
    rows = max(1, math.ceil(len(images) / columns))
    heights = [int(round(im.shape[0] * THUMB_WIDTH / im.shape[1])) for im in images] or [1]
    cell_h = max(heights) + CAPTION_HEIGHT
    sheet = np.full((rows * cell_h, columns * THUMB_WIDTH, 3), 255, np.uint8)
    for i, image in enumerate(images):
        factor = THUMB_WIDTH / image.shape[1]
        thumb = cv2.resize(image, (THUMB_WIDTH, heights[i]), interpolation=cv2.INTER_AREA)
        thumb = np.ascontiguousarray(thumb)
        for points, colour in outlines[i] if outlines else []:
            ring = np.round(np.asarray(points) * factor).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(thumb, [ring], True, tuple(int(c) for c in colour), 1, cv2.LINE_AA)
        y, x = (i // columns) * cell_h, (i % columns) * THUMB_WIDTH
        sheet[y : y + heights[i], x : x + THUMB_WIDTH] = thumb
        for line, text in enumerate(captions[i]):
            cv2.putText(
                sheet,
                text,
                (x + 4, y + heights[i] + 15 + 17 * line),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.42,
                (0, 0, 0) if line == 0 else (90, 90, 90),
                1,
                cv2.LINE_AA,
            )
    return sheet


def _where(source: FrameSource, index: int, row: pd.Series) -> str:
    """The caption's second line: time into the drive (or the file name) and the score."""
    if source.stamps is not None:
        seconds = (int(source.stamps[index]) - int(source.stamps[0])) * 1e-9
        return f"t = {seconds:.1f} s, score {row['score']:.2f}"
    name = source.names[index]
    return f"{name if len(name) <= 24 else '...' + name[-21:]}, score {row['score']:.2f}"


def outline_legend_entries(ontology: Ontology) -> list[tuple[str, np.ndarray]]:
    """The entries of the preview's legend: a swatch per class and the unassigned regions.

    Unassigned in the words of every other picture and report (``report.UNASSIGNED_LEGEND``).
    """
    from fewshot_seg.evaluate.report import UNASSIGNED_LEGEND

    unassigned = np.broadcast_to(_outline_colour(IGNORE_INDEX, ontology), (SWATCH, SWATCH, 3))
    return [*class_swatches(ontology), (UNASSIGNED_LEGEND, unassigned)]


def outline_legend(ontology: Ontology, width: int) -> np.ndarray:
    """The legend of the preview's outlines (:func:`outline_legend_entries`)."""
    return legend_strip(outline_legend_entries(ontology), width)


def _outline_colour(class_index: int, ontology: Ontology) -> np.ndarray:
    """The class colour; magenta for unassigned (255) regions, as the evaluation draws them."""
    if class_index < ontology.num_classes:
        return ontology.colors[class_index]
    return np.array([255, 0, 255], np.uint8)


def frame_polygons(
    predictor: Predictor, rgb: np.ndarray, *, ontology: Ontology, config: SelectConfig
) -> list[Polygon]:
    """The pre-annotation polygons of one (H, W, 3) uint8 RGB frame, at its stored size.

    The model's confident prediction (the config's threshold) as simplified polygons
    (:func:`fewshot_seg.select.preannotate.confident_polygons`).
    """
    from fewshot_seg.evaluate.predict import class_map
    from fewshot_seg.select import preannotate

    height, width = rgb.shape[:2]
    probs = predictor.probabilities(predictor.prepare(rgb)[None], (height, width))[0]
    return preannotate.confident_polygons(
        class_map(probs, config.threshold),
        num_classes=ontology.num_classes,
        epsilon_px=config.preannotation.epsilon_px,
        min_area_px=config.preannotation.min_area_px,
    )


def score_polygons(polygons: list[Polygon], truth: np.ndarray | None) -> tuple[float, float]:
    """``(preannotated_share, preannotation_accuracy)`` of a frame; NaN without a truth."""
    from fewshot_seg.select import preannotate

    if truth is None:
        return math.nan, math.nan
    painted = preannotate.rasterise(polygons, *truth.shape[:2])
    return preannotate.preannotation_score(painted, truth)


def preannotation_scores(
    predictor: Predictor,
    source: FrameSource,
    picks: list[int],
    *,
    ontology: Ontology,
    config: SelectConfig,
    truth: Callable[[int], np.ndarray | None],
) -> list[tuple[float, float]]:
    """What a labeller saves on each pick: :func:`score_polygons` of its pre-annotation."""
    from fewshot_seg.formats.images import read_rgb

    return [
        score_polygons(
            frame_polygons(predictor, read_rgb(source.paths[i]), ontology=ontology, config=config),
            truth(i),
        )
        for i in picks
    ]


def write_selection(
    root: Path,
    predictor: Predictor,
    source: FrameSource,
    *,
    picks: list[int],
    selection: pd.DataFrame,
    table: pd.DataFrame,
    ontology: Ontology,
    config: SelectConfig,
    progress: Callable[[int, int], None] | None = None,
    truth: Callable[[int], np.ndarray | None] | None = None,
) -> None:
    """Fill the (temporary) output folder ``root``; see :mod:`fewshot_seg.select.selection`.

    ``truth(frame index)`` gives a pick's true (H, W) classes in the model's ontology (None:
    the frame has none): each pick's pre-annotation is then scored against it
    (``preannotated_share`` and ``preannotation_accuracy`` in selection.csv).
    """
    from fewshot_seg.formats.images import read_rgb, write_rgb
    from label_tools.writers import PreannotatedImage, write_cvat_xml, write_labelme_json

    images_dir = root / "images"
    images_dir.mkdir()
    annotated = []
    thumbs, captions, outlines = [], [], []
    scores: list[tuple[float, float]] = []
    for n, (index, (_, row)) in enumerate(zip(picks, selection.iterrows(), strict=True)):
        path, name = source.paths[index], source.names[index]
        shutil.copyfile(path, images_dir / name)
        rgb = read_rgb(path)
        height, width = rgb.shape[:2]
        polygons = frame_polygons(predictor, rgb, ontology=ontology, config=config)
        annotated.append(PreannotatedImage(name, width, height, polygons))
        scores.append(score_polygons(polygons, truth(index) if truth is not None else None))
        write_labelme_json(
            images_dir / f"{Path(name).stem}.json",
            name,
            width=width,
            height=height,
            polygons=polygons,
            ontology=ontology,
        )
        thumbs.append(rgb)
        captions.append((f"#{int(row['rank'])} {row['why']}", _where(source, index, row)))
        outlines.append([(p.points, _outline_colour(p.class_index, ontology)) for p in polygons])
        if progress is not None:
            progress(n + 1, len(picks))
    write_cvat_xml(root / "annotations.xml", annotated, ontology)
    if truth is not None:
        selection = selection.assign(
            preannotated_share=[s for s, _ in scores],
            preannotation_accuracy=[a for _, a in scores],
        )
    write_selection_csv(root, selection)
    table.to_parquet(root / "signals.parquet", index=False)
    sheet = contact_sheet(thumbs, captions, outlines)
    write_rgb(
        root / "preview.png", np.concatenate([sheet, outline_legend(ontology, sheet.shape[1])])
    )
