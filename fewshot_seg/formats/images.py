"""Reading and writing images and label maps, with every failure as a FewshotError.

Label maps are 8-bit single-channel PNGs whose values are class indices (255 = unlabelled).
Palette ("P") PNGs are read as their indices, never converted to colours: that is how YCOR
stores its classes. Encoding uses OpenCV, the fastest PNG / JPEG codec available here.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology

# Labels compress well at a low zlib level; level 1 is several times faster than the default
# and the files stay small (long runs of one class). libpng's default tries all five row
# filters on every row, which cost 3/4 of a label's encoding: a label map is runs of one
# value, which no filter shortens, so labels are written unfiltered (YCOR labels, 1024x544:
# 0.26x the time, the same bytes; benchmarks/bench_remap.py measures it). Images take
# libpng's fast filter set (None, Sub, Up): a YCOR photo, 1024x544, in 49 ms instead of 91
# and 0.4 % smaller.


def _png_params(row_filter: str) -> list[int]:
    """cv2.imencode's PNG parameters: zlib level 1 and ``row_filter`` (a cv2 constant's name).

    OpenCV < 4.11 has no filter choice; there the encoder keeps libpng's default.
    """
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        params += [cv2.IMWRITE_PNG_FILTER, getattr(cv2, row_filter)]
    return params


_PNG_LABEL_PARAMS = _png_params("IMWRITE_PNG_FILTER_NONE")
_PNG_IMAGE_PARAMS = _png_params("IMWRITE_PNG_FAST_FILTERS")
_JPEG_PARAMS = [cv2.IMWRITE_JPEG_QUALITY, 95]

# Decoding errors PIL raises for corrupt or truncated files.
_DECODE_ERRORS = (
    UnidentifiedImageError,
    OSError,
    SyntaxError,
    ValueError,
    Image.DecompressionBombError,
)


def image_size(path: str | os.PathLike[str]) -> tuple[int, int]:
    """(width, height) of an image from its header, without decoding the pixels."""
    try:
        with Image.open(path) as im:
            width, height = im.size
            return int(width), int(height)
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except _DECODE_ERRORS as exc:
        raise FewshotError(path, f"not a readable image: {exc}") from None


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _grey_png(path: str | os.PathLike[str]) -> np.ndarray | None:
    """An 8-bit grey PNG's values by OpenCV (about 4x faster than PIL), else None.

    Training reads every label once per sample and epoch. Decided from the file's first 26
    bytes, before decoding: the PNG signature (a JPEG named ``.png`` goes to PIL, which refuses
    it) and the IHDR chunk's bit depth 8 and colour type 0 (grey). Palette, 16-bit, colour and
    grey-with-alpha PNGs go to PIL without a first decode here (OpenCV would turn a palette's
    indices into colours).
    """
    try:
        with open(path, "rb") as handle:
            head = handle.read(26)
    except OSError:
        return None  # PIL reports it
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    if head[24] != 8 or head[25] != 0:  # bit depth, colour type
        return None
    label = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if label is None or label.ndim != 2 or label.dtype != np.uint8:
        return None
    grey: np.ndarray = label
    return grey


def read_label(path: str | os.PathLike[str], ontology: Ontology | None = None) -> np.ndarray:
    """Raw label values of a label image.

    Args:
        path: an index PNG (mode L or P: pixel values are ids / palette indices), a 16-bit
            PNG, or an RGB(A) colour PNG; any other format (JPEG above all) is refused.
        ontology: for colour PNGs, the ontology whose colours (``Ontology.colors``) identify
            the classes; each colour is matched exactly and replaced by that class's ``ids``
            value.

    Returns:
        (H, W) uint8 (uint16 for 16-bit PNGs) raw values.

    Raises:
        FewshotError: missing, undecodable or non-PNG file, a colour PNG without ontology, or a
            colour that is no class's colour.
    """
    fast = _grey_png(path)
    if fast is not None:
        return fast
    try:
        with Image.open(path) as im:
            # Pillow names the format from the file's signature, whatever its extension: a
            # JPEG's lossy compression shifts class values at every edge, silently while
            # they stay in range.
            if im.format != "PNG":
                raise FewshotError(
                    path,
                    f"label is a {im.format or 'non-PNG'} file, not a lossless PNG "
                    "(re-export the labels as PNG)",
                )
            im.load()
            mode = im.mode
            if mode in ("P", "L"):
                return np.asarray(im, dtype=np.uint8)
            if mode in ("I;16", "I;16B", "I;16L", "I"):
                values = np.asarray(im)
                if values.min() < 0 or values.max() > 65535:
                    raise FewshotError(path, "label values outside 0..65535")
                return values.astype(np.uint16)
            if mode in ("RGB", "RGBA", "LA"):
                rgb = np.asarray(im.convert("RGB"))
            else:
                raise FewshotError(path, f"unsupported label image mode {mode}")
    except FileNotFoundError:
        raise FewshotError(path, "no such file") from None
    except FewshotError:
        raise
    except _DECODE_ERRORS as exc:
        raise FewshotError(path, f"not a readable label image: {exc}") from None
    if ontology is None:
        raise FewshotError(path, "colour label image but no ontology to match its colours")
    return colours_to_ids(rgb, ontology, path)


def colours_to_ids(
    rgb: np.ndarray, ontology: Ontology, where: str | os.PathLike[str] = ""
) -> np.ndarray:
    """Exact colour matching of an (H, W, 3) uint8 RGB label to the ontology's raw ids."""
    code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    table = (
        (ontology.colors[:, 0].astype(np.int32) << 16)
        | (ontology.colors[:, 1].astype(np.int32) << 8)
        | ontology.colors[:, 2]
    )
    order = np.argsort(table)
    position = np.searchsorted(table[order], code)
    position = np.clip(position, 0, len(table) - 1)
    matched = table[order][position] == code
    if not matched.all():
        bad = np.unique(code[~matched])[:8]
        found = ", ".join(f"({v >> 16},{(v >> 8) & 255},{v & 255})" for v in bad)
        raise FewshotError(where, f"colours that are no class of {ontology.name}: {found}")
    ids = ontology.ids[order][position]
    label: np.ndarray = ids.astype(np.uint8 if ids.max() < 256 else np.uint16)
    return label


_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", 0)


def read_rgb(path: str | os.PathLike[str]) -> np.ndarray:
    """An image as (H, W, 3) uint8 RGB."""
    if not Path(path).is_file():
        raise FewshotError(path, "no such file")
    data = np.fromfile(path, dtype=np.uint8)
    with warnings.catch_warnings():
        # OpenCV >= 4.10 decodes straight to RGB (one pass less); older ones give BGR.
        rgb = cv2.imdecode(data, _IMREAD_RGB or cv2.IMREAD_COLOR) if data.size else None
    if rgb is None:
        raise FewshotError(path, "not a readable image")
    return rgb if _IMREAD_RGB else cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)


def encode_label_png(label: np.ndarray) -> bytes:
    """PNG bytes of an (H, W) uint8 label map (8-bit, single channel)."""
    if label.ndim != 2 or label.dtype != np.uint8:
        raise ValueError(f"label must be (H, W) uint8, got {label.shape} {label.dtype}")
    ok, buf = cv2.imencode(".png", label, _PNG_LABEL_PARAMS)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_label(path: str | os.PathLike[str], label: np.ndarray) -> None:
    """Write an (H, W) uint8 label map as an 8-bit single-channel PNG."""
    Path(path).write_bytes(encode_label_png(label))


def encode_palette_png(label: np.ndarray, palette: dict[int, tuple[int, int, int]]) -> bytes:
    """PNG bytes of an (H, W) uint8 label map as a palette ("P") PNG.

    The pixel values stay the indices (``np.array(Image.open(path))`` and :func:`read_label`
    give them back); ``palette`` colours the indices it names (RGB), the others black, so an
    image viewer shows the classes instead of a black picture. OpenCV's ``imread`` expands a
    palette to colours: read these with PIL or :func:`read_label`.
    """
    if label.ndim != 2 or label.dtype != np.uint8:
        raise ValueError(f"label must be (H, W) uint8, got {label.shape} {label.dtype}")
    import io

    table = np.zeros((256, 3), np.uint8)
    for index, colour in palette.items():
        table[index] = colour
    image = Image.frombytes("P", (label.shape[1], label.shape[0]), np.ascontiguousarray(label))
    image.putpalette(table.ravel().tolist())
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def write_palette_label(
    path: str | os.PathLike[str], label: np.ndarray, palette: dict[int, tuple[int, int, int]]
) -> None:
    """Write an (H, W) uint8 label map as a palette PNG (:func:`encode_palette_png`)."""
    Path(path).write_bytes(encode_palette_png(label, palette))


def write_rgb(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image; the format follows the suffix (.png / .jpg)."""
    suffix = Path(path).suffix.lower()
    params = _JPEG_PARAMS if suffix in (".jpg", ".jpeg") else _PNG_IMAGE_PARAMS
    ok, buf = cv2.imencode(suffix, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError(f"encoding {suffix} failed")
    Path(path).write_bytes(buf.tobytes())
