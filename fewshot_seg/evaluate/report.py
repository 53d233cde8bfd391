"""The report folder of ``fewshot eval``.

Its files::

    OUT/
      metrics.json     # docs/evaluation.md, exactly: ontology, threshold, classes, iou, miou,
                       #   pixels, unassigned_fraction, scale
      per_class.csv    # class, iou, tp, fp, fn, labelled / predicted / unassigned pixels
      table.md         # the paper's Table 1 layout (one row)
      per_image.csv    # id, pixels, miou, accuracy, unassigned_fraction, iou_<class>
      confusion.png    # row-normalised confusion with an "unassigned" column, class names
      samples/<id>.png # image | ground truth | prediction | errors, with a legend

Figures use matplotlib when it is installed (confusion.png) and fall back to PIL; the
qualitative samples are drawn with OpenCV, which is always there.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from fewshot_seg.core.figures import SWATCH, class_swatches, legend_strip
from fewshot_seg.core.metric import ConfusionMatrix, is_unassigned
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology
from fewshot_seg.formats.eval_report import write_eval_metrics
from fewshot_seg.formats.images import write_rgb

UNASSIGNED_COLOUR = (255, 0, 255)
"""Magenta hatching marks pixels below the confidence threshold in every picture."""

UNASSIGNED_LEGEND = "unassigned (below threshold)"
"""The legend's words for those pixels, in every picture (the select preview's too)."""

RIGHT_COLOUR = (40, 180, 40)
"""Green: a pixel of the errors panel predicted as its true class."""

WRONG_CLASS_COLOUR = (255, 140, 0)
"""Orange: a pixel predicted as another class. No class of the shipped ontologies has a colour
near it (the obstacle red did: the panel read as "obstacle" where it meant "wrong")."""

TABLE1_KEYS = ("Out-of-biome samples", "In-biome samples")


def spread_indices(total: int, count: int) -> list[int]:
    """``count`` indices spread evenly over ``range(total)`` (all of them if fewer)."""
    if total <= 0 or count <= 0:
        return []
    if count >= total:
        return list(range(total))
    return sorted({int(round(v)) for v in np.linspace(0, total - 1, count)})


def format_percent(value: float | None) -> str:
    """One decimal, ``–`` for a null (empty union) or NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.1f}"


# ----------------------------------------------------------------------------- tables


def per_image_row(sample_id: str, matrix: ConfusionMatrix, ontology: Ontology) -> dict[str, Any]:
    """One ``per_image.csv`` row from the image's own confusion (IoU in percent, NaN empty)."""
    m = matrix.matrix.cpu().numpy()
    pixels = int(m.sum())
    tp = np.diag(m[:, : ontology.num_classes]).sum()
    miou = matrix.miou()
    row: dict[str, Any] = {
        "id": sample_id,
        "pixels": pixels,
        "miou": miou,
        "accuracy": 100.0 * tp / pixels if pixels else float("nan"),
        "unassigned_fraction": matrix.unassigned_fraction(),
    }
    for name, value in zip(ontology.classes, matrix.iou(), strict=True):
        row[f"iou_{name}"] = value
    return row


def per_class_frame(matrix: ConfusionMatrix, ontology: Ontology) -> pd.DataFrame:
    """``per_class.csv``: IoU (percent, empty for a null) and the counts behind it."""
    m = matrix.matrix.cpu().numpy().astype(np.int64)
    c = ontology.num_classes
    tp = np.diag(m[:, :c])
    return pd.DataFrame(
        {
            "class": list(ontology.classes),
            "iou": matrix.iou(),
            "tp": tp,
            "fp": m[:, :c].sum(axis=0) - tp,
            "fn": m.sum(axis=1) - tp,
            "labelled_pixels": m.sum(axis=1),
            "predicted_pixels": m[:, :c].sum(axis=0),
            "unassigned_pixels": m[:, c],
        }
    )


def table1_markdown(
    rows: Sequence[dict[str, str]], classes: Sequence[str], caption: str = ""
) -> str:
    """The paper's Table 1: one row per (out-of-biome, in-biome) composition.

    Args:
        rows: mappings with the two :data:`TABLE1_KEYS`, one cell per class name and
            ``mIoU``, every value already formatted.
        classes: the column order.
        caption: a line printed under the table.
    """
    header = [*TABLE1_KEYS, *classes, "mIoU"]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---:" for _ in header) + "|",
    ]
    for row in rows:
        lines.append("| " + " | ".join(str(row.get(k, "–")) for k in header) + " |")
    if caption:
        lines += ["", caption]
    return "\n".join(lines) + "\n"


def training_counts(
    checkpoint: Path, test_biomes: set[str] | None = None
) -> tuple[int, int] | None:
    """(out-of-biome, in-biome) samples trained on, from the run folder of a checkpoint.

    The run's ``composition.csv`` sits in the run folder, above ``checkpoints/``. Only the
    samples the model was trained on count: of N in-biome shots split 80/20, the 80 % (the
    validation share only picked the checkpoint). With ``test_biomes`` (the biomes of the
    samples scored), in-biome samples of another biome count 0: on that test set they are
    not in-biome. Samples without a biome (either side) are taken as in-biome.
    """
    candidates = [checkpoint, checkpoint.parent, checkpoint.parent.parent]
    for folder in candidates:
        path = folder / "composition.csv"
        if path.is_file():
            try:
                frame = pd.read_csv(path, dtype=str, keep_default_na=False)
                trained = frame[frame["role"] == "train"]
                out_of_biome = int((trained["origin"] == "out_of_biome").sum())
                in_biome = trained[trained["origin"] == "in_biome"]
                if test_biomes and "" not in test_biomes:
                    in_biome = in_biome[
                        in_biome["biome"].isin(test_biomes) | (in_biome["biome"] == "")
                    ]
                return out_of_biome, len(in_biome)
            except (KeyError, pd.errors.ParserError, pd.errors.EmptyDataError):
                return None
    return None


#: ``fewshot eval`` warns when more than this share of the labelled pixels is unassigned.
UNASSIGNED_WARNING = 0.5


def result_warnings(
    matrix: ConfusionMatrix, ontology: Ontology, checkpoint: Path | None = None
) -> list[str]:
    """The warnings of an evaluation of a model that learned little (docs/evaluation.md).

    More than :data:`UNASSIGNED_WARNING` of the labelled pixels unassigned (the model is
    unsure of most of each image), and classes with labelled pixels that it never predicted
    (on no labelled pixel, at the threshold). Each ends with what usually helps; with a
    checkpoint of a run folder, how long that run trained.
    """
    per_class = per_class_frame(matrix, ontology)
    found = []
    share = matrix.unassigned_fraction()
    if matrix.pixels and share > UNASSIGNED_WARNING:
        found.append(
            f"{100 * share:.0f}% of the labelled pixels are unassigned (below p >= "
            f"{matrix.threshold:g}): the model is unsure of most of what it sees"
        )
    missed = per_class[(per_class["labelled_pixels"] > 0) & (per_class["predicted_pixels"] == 0)]
    if len(missed):
        held = 100 * missed["labelled_pixels"].sum() / max(matrix.pixels, 1)
        found.append(
            f"{', '.join(missed['class'])} never predicted though "
            f"{'they hold' if len(missed) > 1 else 'it holds'} {held:.0f}% of the labelled pixels"
        )
    if not found:
        return []
    hint = "; a model trained longer usually does better"
    epochs = _epochs_trained(checkpoint) if checkpoint is not None else None
    if epochs is not None:
        hint += (
            f" (this run trained {epochs} epoch{'' if epochs == 1 else 's'}: "
            "`fewshot train ... --resume --epochs N` goes on)"
        )
    return [text + hint for text in found]


def _epochs_trained(checkpoint: Path) -> int | None:
    """The epochs of the run folder a checkpoint lies in (its ``metrics.csv``), if any."""
    for folder in (checkpoint, checkpoint.parent, checkpoint.parent.parent):
        path = folder / "metrics.csv"
        if path.is_file():
            try:
                return len(pd.read_csv(path))
            except (pd.errors.ParserError, pd.errors.EmptyDataError):
                return None
    return None


def _csv(frame: pd.DataFrame) -> str:
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, float_format="%.4f")
    return buffer.getvalue()


def report_metrics(
    matrix: ConfusionMatrix,
    ontology: Ontology,
    *,
    scale: tuple[int, int] | None,
    refine: dict[str, float] | None = None,
) -> dict[str, Any]:
    """The ``metrics.json`` mapping: the matrix's figures, the inference size, the refinement."""
    metrics = matrix.to_dict(ontology.classes, ontology.name)
    metrics["scale"] = list(scale) if scale else None
    metrics["refine"] = refine
    return metrics


def write_report(
    folder: Path,
    matrix: ConfusionMatrix,
    ontology: Ontology,
    *,
    per_image: list[dict[str, Any]],
    counts: tuple[int, int] | None = None,
    scale: tuple[int, int] | None = None,
    refine: dict[str, float] | None = None,
) -> None:
    """Write every file of the report folder except ``samples/`` into ``folder``.

    ``folder`` is the temporary folder of an atomic directory, so plain writes are safe.
    ``scale`` is the (width, height) the model saw the images at (None: as stored, or saved
    probabilities), recorded in ``metrics.json`` with ``refine``, the guided filter's
    settings (None: the model's own probabilities).
    """
    metrics = report_metrics(matrix, ontology, scale=scale, refine=refine)
    write_eval_metrics(folder, metrics)
    (folder / "per_class.csv").write_text(_csv(per_class_frame(matrix, ontology)), "utf-8")
    columns = ["id", "pixels", "miou", "accuracy", "unassigned_fraction"]
    columns += [f"iou_{c}" for c in ontology.classes]
    (folder / "per_image.csv").write_text(_csv(pd.DataFrame(per_image, columns=columns)), "utf-8")
    row = {
        TABLE1_KEYS[0]: "–" if counts is None else str(counts[0]),
        TABLE1_KEYS[1]: "–" if counts is None else str(counts[1]),
        "mIoU": format_percent(metrics["miou"]),
        **{name: format_percent(metrics["iou"][name]) for name in ontology.classes},
    }
    caption = (
        f"IoU (%) on {metrics['pixels']} labelled pixels; a pixel counts as a class only at "
        f"softmax probability >= {matrix.threshold:g} "
        f"({100 * metrics['unassigned_fraction']:.1f}% of labelled pixels unassigned)."
    )
    (folder / "table.md").write_text(table1_markdown([row], ontology.classes, caption), "utf-8")
    write_confusion_png(folder / "confusion.png", matrix, ontology)


# ----------------------------------------------------------------------------- figures


def row_normalised(matrix: ConfusionMatrix) -> np.ndarray:
    """(C, C + 1) float64: each true class's row as shares of its labelled pixels (0 empty)."""
    m = matrix.matrix.cpu().numpy().astype(np.float64)
    sums = m.sum(axis=1, keepdims=True)
    return np.divide(m, sums, out=np.zeros_like(m), where=sums > 0)


def write_confusion_png(path: Path, matrix: ConfusionMatrix, ontology: Ontology) -> str:
    """Draw the row-normalised confusion; returns the library used (matplotlib or PIL)."""
    shares = row_normalised(matrix)
    columns = [*ontology.classes, "unassigned"]
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        _confusion_pil(path, shares, list(ontology.classes), columns)
        return "PIL"
    _confusion_matplotlib(path, shares, list(ontology.classes), columns, matrix.threshold)
    return "matplotlib"


def _confusion_matplotlib(
    path: Path, shares: np.ndarray, rows: list[str], columns: list[str], threshold: float
) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    size = 1.0 + 0.75 * len(columns)
    figure = Figure(figsize=(size + 1.5, size), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    image = axes.imshow(100 * shares, cmap="Blues", vmin=0, vmax=100)
    axes.set_xticks(range(len(columns)), columns, rotation=45, ha="right")
    axes.set_yticks(range(len(rows)), rows)
    axes.set_xlabel(f"predicted (p >= {threshold:g})")
    axes.set_ylabel("ground truth")
    axes.set_title("confusion, % of each true class")
    for (r, c), value in np.ndenumerate(shares):
        colour = "white" if value > 0.6 else "black"
        axes.text(c, r, f"{100 * value:.1f}", ha="center", va="center", color=colour, fontsize=8)
    figure.colorbar(image, ax=axes, fraction=0.046, pad=0.04)
    figure.tight_layout()
    figure.savefig(path, format="png")


def _confusion_pil(path: Path, shares: np.ndarray, rows: list[str], columns: list[str]) -> None:
    from PIL import Image, ImageDraw

    cell, left, top = 56, 110, 110
    image = Image.new(
        "RGB", (left + cell * len(columns) + 10, top + cell * len(rows) + 10), "white"
    )
    draw = ImageDraw.Draw(image)
    for c, name in enumerate(columns):
        draw.text((left + c * cell + 2, top - 14 - 12 * (c % 2)), name[:10], fill="black")
    for r, name in enumerate(rows):
        draw.text((4, top + r * cell + cell // 2 - 5), name[:16], fill="black")
        for c in range(len(columns)):
            value = float(shares[r, c])
            shade = int(255 - 200 * value)
            box = (
                left + c * cell,
                top + r * cell,
                left + (c + 1) * cell - 1,
                top + (r + 1) * cell - 1,
            )
            draw.rectangle(box, fill=(shade, shade, 255), outline="gray")
            draw.text(
                (box[0] + 8, box[1] + cell // 2 - 5),
                f"{100 * value:.1f}",
                fill="white" if value > 0.6 else "black",
            )
    image.save(path, format="PNG")


def hatch_mask(height: int, width: int, period: int = 6) -> np.ndarray:
    """(H, W) bool diagonal stripes, the pattern of unassigned pixels."""
    yy, xx = np.mgrid[0:height, 0:width]
    return ((yy + xx) // (period // 2)) % 2 == 0


def prediction_picture(rgb: np.ndarray, pred: np.ndarray, ontology: Ontology) -> np.ndarray:
    """Prediction colours over the image, unassigned pixels hatched magenta.

    Args:
        rgb: (H, W, 3) uint8 image.
        pred: (H, W) integer class indices; C (or 255) where below the threshold.
        ontology: class colours.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    from fewshot_seg.labels.show import overlay

    unassigned = is_unassigned(pred, ontology.num_classes)
    assigned = np.where(unassigned, IGNORE_INDEX, pred).astype(np.uint8)
    out = overlay(rgb, assigned, ontology=ontology)
    hatch = hatch_mask(*pred.shape)
    out[unassigned & hatch] = UNASSIGNED_COLOUR
    out[unassigned & ~hatch] = (out[unassigned & ~hatch] // 3).astype(np.uint8)
    return out


def error_picture(label: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """Green correct, orange wrong class, magenta hatched unassigned, grey unlabelled."""
    out = np.full((*label.shape, 3), 128, dtype=np.uint8)
    labelled = label != IGNORE_INDEX
    unassigned = labelled & is_unassigned(pred, num_classes)
    correct = labelled & (pred == label)
    wrong = labelled & ~correct & ~unassigned
    out[correct] = RIGHT_COLOUR
    out[wrong] = WRONG_CLASS_COLOUR
    hatch = hatch_mask(*label.shape)
    out[unassigned & hatch] = UNASSIGNED_COLOUR
    out[unassigned & ~hatch] = 0
    return out


def _caption(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((22, panel.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def legend(
    ontology: Ontology, width: int, *, unlabelled: bool = True, errors: bool = False
) -> np.ndarray:
    """A strip of swatches: every class, "unassigned" (hatched) and "unlabelled".

    "unlabelled" only with ``unlabelled``: where a picture shows ground truth; "right" and
    "wrong class" only with ``errors``: where it has an errors panel.
    """
    hatched = np.zeros((SWATCH, SWATCH, 3), dtype=np.uint8)
    hatched[hatch_mask(SWATCH, SWATCH)] = UNASSIGNED_COLOUR
    grey = np.full((SWATCH, SWATCH, 3), 128, dtype=np.uint8)
    entries = [*class_swatches(ontology), (UNASSIGNED_LEGEND, hatched)]
    if unlabelled:
        entries.append(("unlabelled: clear / grey", grey))
    if errors:
        for name, colour in (
            ("errors: right", RIGHT_COLOUR),
            ("errors: wrong class", WRONG_CLASS_COLOUR),
        ):
            entries.append(
                (name, np.broadcast_to(np.asarray(colour, np.uint8), (SWATCH, SWATCH, 3)))
            )
    return legend_strip(entries, width, item_width=230)


#: The narrowest legend under an overlay (two entries a row), pixels.
MIN_LEGEND_WIDTH = 460


def overlay_with_legend(picture: np.ndarray, ontology: Ontology) -> np.ndarray:
    """A prediction overlay (H, W, 3) with the class legend under it.

    The top-left (H, W) block is the overlay itself, pixel for pixel on the image; a narrow
    image is padded white on its right so that the legend stays readable.
    """
    height, width = picture.shape[:2]
    strip = legend(ontology, max(width, MIN_LEGEND_WIDTH), unlabelled=False)
    canvas = np.full((height + strip.shape[0], strip.shape[1], 3), 255, dtype=np.uint8)
    canvas[:height, :width] = picture
    canvas[height:] = strip
    return canvas


def sample_picture(
    rgb: np.ndarray,
    label: np.ndarray,
    pred: np.ndarray,
    *,
    ontology: Ontology,
    threshold: float,
    panel_width: int = 640,
) -> np.ndarray:
    """The qualitative picture of one test image: a 2 x 2 grid and a legend.

    Panels: image; ground truth over it (unlabelled left clear); prediction at the
    threshold over it (unassigned hatched magenta); errors (green right, orange wrong
    class, magenta unassigned, grey unlabelled).

    Args:
        rgb: (H, W, 3) uint8 image.
        label: (H, W) uint8 ground truth (255 unlabelled).
        pred: (H, W) integer prediction (C or 255 unassigned).
        ontology: class names and colours.
        threshold: the confidence rule the prediction was made with (in the caption).
        panel_width: width of each panel in pixels (the image is scaled to it).
    """
    from fewshot_seg.labels.show import overlay

    height, width = label.shape
    size = (panel_width, max(1, round(height * panel_width / width)))
    # Shrink first (image by area, classes by nearest neighbour), then draw: class colours
    # stay exact and the hatching of unassigned pixels stays crisp at the panel's size.
    if size != (width, height):
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        label = cv2.resize(label, size, interpolation=cv2.INTER_NEAREST)
        pred = cv2.resize(pred.astype(np.int32), size, interpolation=cv2.INTER_NEAREST)
    panels = [
        (rgb, "image"),
        (overlay(rgb, label, ontology=ontology), "ground truth"),
        (prediction_picture(rgb, pred, ontology), f"prediction (p >= {threshold:g})"),
        (error_picture(label, pred, ontology.num_classes), "errors: green right, orange wrong"),
    ]
    tiles = [_caption(picture, text) for picture, text in panels]
    grid = np.concatenate(
        [np.concatenate(tiles[:2], axis=1), np.concatenate(tiles[2:], axis=1)], axis=0
    )
    return np.concatenate([grid, legend(ontology, grid.shape[1], errors=True)], axis=0)


def write_sample(
    path: Path,
    rgb: np.ndarray,
    label: np.ndarray,
    *,
    pred: np.ndarray,
    ontology: Ontology,
    threshold: float,
) -> None:
    """Write :func:`sample_picture` as a PNG (the parent folder is created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_rgb(path, sample_picture(rgb, label, pred, ontology=ontology, threshold=threshold))
