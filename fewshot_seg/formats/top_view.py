"""``bev.png``, the map folder's top view, and the point drawings of the figures.

The top view by class with metric axes, a scale bar, the vehicle track and a legend, drawn
with PIL (docs/formats.md, "The semantic voxel map"); written through a temporary sibling.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fewshot_seg.core.atomic import atomic_path
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.map_folder import UNSEEN_COLOUR, class_colours

if TYPE_CHECKING:  # PIL is imported where it is used
    from PIL import ImageDraw


@dataclass(frozen=True)
class BevGrid:
    """Where the top view's pixels lie in the world.

    Attributes:
        origin: (2,) int voxel index (ix, iy) of the bottom-left pixel.
        step: voxels per pixel (a large map is downsampled).
        width, height: pixels.
        voxel_size: metres per voxel.
    """

    origin: np.ndarray
    step: int
    width: int
    height: int
    voxel_size: float

    @property
    def metres_per_pixel(self) -> float:
        """Metres of the world per pixel of the top view."""
        return self.voxel_size * self.step

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) float (column, row) pixel centres of (N, 2) world x, y (m); y up."""
        cells = np.asarray(xy, np.float64) / self.metres_per_pixel - self.origin / self.step
        return np.stack([cells[:, 0], self.height - cells[:, 1]], axis=1)


def bev_grid(index: np.ndarray, voxel_size: float, max_pixels: int = 2048) -> BevGrid:
    """The pixel grid of the top view of voxels ``index`` ((V, 3) int, V > 0)."""
    low, high = index[:, :2].min(0), index[:, :2].max(0)
    step = max(1, int(np.ceil((high - low + 1).max() / max_pixels)))
    width, height = ((high - low) // step + 1).tolist()
    return BevGrid(low.astype(np.int64), step, int(width), int(height), float(voxel_size))


def bev_image(
    index: np.ndarray,
    cls: np.ndarray,
    *,
    ontology: Ontology,
    max_pixels: int = 2048,
    voxel_size: float = 1.0,
) -> np.ndarray:
    """Top view by class: per (ix, iy) column the class of its highest semantic voxel.

    Args:
        index: (V, 3) int voxel indices.
        cls: (V,) int16 classes (-1 = none).
        ontology: the class colours.
        max_pixels: the longer side is downsampled to at most this many pixels.
        voxel_size: metres per voxel (only for the grid, see :func:`bev_grid`).

    Returns:
        (H, W, 3) uint8 RGB, x to the right and y up (north up); columns with geometry but no
        semantics are grey, empty columns white.
    """
    index = np.asarray(index, dtype=np.int64)
    if len(index) == 0:
        return np.full((64, 64, 3), 255, dtype=np.uint8)
    grid = bev_grid(index, voxel_size, max_pixels)
    cell = (index[:, :2] - grid.origin) // grid.step
    # Draw low voxels first so the highest of each column is the one left (semantic voxels
    # after geometry-only ones at the same height).
    order = np.lexsort((cls >= 0, index[:, 2]))
    image = np.full((grid.height, grid.width, 3), 255, dtype=np.uint8)
    colours = class_colours(cls, ontology)
    image[grid.height - 1 - cell[order, 1], cell[order, 0]] = colours[order]
    return image


def nice_length(metres: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above ``metres`` (> 0): a scale bar or tick step."""
    power = 10.0 ** np.floor(np.log10(metres))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= metres * (1 + 1e-9)))


TRACK_COLOUR = (0, 0, 0)  # the vehicle track on bev.png
_MARGIN_LEFT, _MARGIN_BOTTOM, _LEGEND_WIDTH, _ROW_HEIGHT = 56, 56, 150, 18
_MARGIN_TOP = 20  # the title's line


def bev_title(voxels: int, voxel_size: float) -> str:
    """The default title of ``bev.png``: what it shows (it fits the narrowest picture)."""
    return f"top view: class of the highest voxel ({voxels} voxels of {voxel_size:g} m)"


def write_bev(
    path: str | os.PathLike[str],
    index: np.ndarray,
    cls: np.ndarray,
    *,
    ontology: Ontology,
    voxel_size: float = 1.0,
    track: np.ndarray | None = None,
    title: str | None = None,
) -> None:
    """``bev.png``: the top view with a title, metric axes, a scale bar, the track and a legend.

    Axes x right, y up, in metres; the vehicle track is a black line from a hollow circle at the
    start to a dot at the end; the legend of class colours and names is on its right; the
    title above says what the picture shows.

    Args:
        path: the PNG file to write (atomically).
        index: (V, 3) int voxel indices.
        cls: (V,) int16 classes (-1 = none).
        ontology: the class names and colours.
        voxel_size: metres per voxel.
        track: (N, 2) vehicle positions x, y (m) in time order, or None.
        title: the line above the view (default: what it shows, the voxel count and size).
    """
    from PIL import Image, ImageDraw

    if title is None:
        title = bev_title(len(index), voxel_size)

    index = np.asarray(index, dtype=np.int64)
    top = bev_image(index, cls, ontology=ontology, voxel_size=voxel_size)
    zoom = max(1, 256 // max(top.shape[:2]))  # tiny maps are enlarged to stay legible
    view = Image.fromarray(top).resize(
        (top.shape[1] * zoom, top.shape[0] * zoom), Image.Resampling.NEAREST
    )
    entries = [
        (name, tuple(int(v) for v in c))
        for name, c in zip(ontology.classes, ontology.colors, strict=True)
    ]
    entries.append(("geometry only", tuple(int(v) for v in UNSEEN_COLOUR)))
    if track is not None and len(index):
        entries.append(("vehicle track", TRACK_COLOUR))
    left, top_y = _MARGIN_LEFT, _MARGIN_TOP
    canvas = Image.new(
        "RGB",
        (
            left + view.width + _LEGEND_WIDTH,
            max(top_y + view.height + _MARGIN_BOTTOM, _ROW_HEIGHT * len(entries) + 8),
        ),
        (255, 255, 255),
    )
    canvas.paste(view, (left, top_y))
    draw = ImageDraw.Draw(canvas)
    draw.text((left, 4), title, fill=(0, 0, 0))
    if len(index):
        grid = bev_grid(index, voxel_size)
        _draw_axes(draw, grid, zoom, (left, top_y), view.size)
        if track is not None and len(track):
            pixels = grid.to_pixels(np.asarray(track)[:, :2]) * zoom + (left, top_y)
            points = [tuple(p) for p in pixels.tolist()]
            if len(points) > 1:
                draw.line(points, fill=TRACK_COLOUR, width=2)
            (x0, y0), (x1, y1) = points[0], points[-1]
            draw.ellipse([x0 - 4, y0 - 4, x0 + 4, y0 + 4], outline=TRACK_COLOUR, width=2)
            draw.ellipse([x1 - 3, y1 - 3, x1 + 3, y1 + 3], fill=TRACK_COLOUR)
    for i, (name, colour) in enumerate(entries):
        x0, y0 = left + view.width + 8, 4 + i * _ROW_HEIGHT
        draw.rectangle([x0, y0, x0 + 12, y0 + 12], fill=colour, outline=(0, 0, 0))
        draw.text((x0 + 18, y0), name, fill=(0, 0, 0))
    with atomic_path(path) as tmp:
        canvas.save(tmp, format="PNG")


def _draw_axes(
    draw: ImageDraw.ImageDraw,
    grid: BevGrid,
    zoom: int,
    corner: tuple[int, int],
    size: tuple[int, int],
) -> None:
    """Ticks in metres along the bottom (x) and left (y) of the view, and a scale bar."""
    left, top = corner
    width, height = size
    metres_per_px = grid.metres_per_pixel / zoom
    x0_m = grid.origin[0] * grid.voxel_size
    y0_m = grid.origin[1] * grid.voxel_size
    black = (0, 0, 0)
    draw.rectangle([left - 1, top - 1, left + width, top + height], outline=black)
    step = nice_length(max(width, height) * metres_per_px / 4)
    for value in np.arange(np.ceil(x0_m / step) * step, x0_m + width * metres_per_px, step):
        x = left + (value - x0_m) / metres_per_px
        draw.line([x, top + height, x, top + height + 4], fill=black)
        draw.text((x - 8, top + height + 6), f"{value:g}", fill=black)
    for value in np.arange(np.ceil(y0_m / step) * step, y0_m + height * metres_per_px, step):
        y = top + height - (value - y0_m) / metres_per_px
        draw.line([left - 5, y, left - 1, y], fill=black)
        draw.text((2, y - 5), f"{value:g}", fill=black)
    draw.text((left + width + 6, top + height + 6), "x (m)", fill=black)
    draw.text((4, top - 16), "y (m)", fill=black)
    bar_m = nice_length(width * metres_per_px / 4)
    bar_px = bar_m / metres_per_px
    y = top + height + 28
    draw.rectangle([left, y, left + bar_px, y + 5], fill=black)
    draw.text((left + bar_px + 6, y - 3), f"{bar_m:g} m", fill=black)


def draw_points(
    image: np.ndarray, uv: np.ndarray, colours: np.ndarray, *, radius: int = 1
) -> np.ndarray:
    """Points drawn over an image (a figure of a projection).

    Args:
        image: (H, W, 3) uint8 RGB.
        uv: (N, 2) float pixel coordinates (u right, v down).
        colours: (N, 3) uint8 RGB per point.
        radius: half-size (pixels) of the square drawn per point.

    Returns:
        a new (H, W, 3) uint8 image.
    """
    out: np.ndarray = image.copy()
    height, width = out.shape[:2]
    centre = np.round(uv).astype(np.int64)
    for du in range(-radius, radius + 1):
        for dv in range(-radius, radius + 1):
            u = np.clip(centre[:, 0] + du, 0, width - 1)
            v = np.clip(centre[:, 1] + dv, 0, height - 1)
            out[v, u] = colours
    return out


def range_colours(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(N, 3) uint8 colours of values on OpenCV's turbo colour map (near red, far blue)."""
    import cv2

    scaled = np.clip((values - vmin) / max(vmax - vmin, 1e-9), 0, 1)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)
    return lut[(255 * (1 - scaled)).astype(np.int64), 0, ::-1]
