"""The classes the mapper treats by their meaning, looked up by name in the map's ontology.

The ontology YAML (``docs/formats.md``, "Ontologies and remaps") gives the class indices;
this module holds the name of the class the mapping rules single out, so that no
mapping module writes a class index or a class name of its own (its index:
:func:`fewshot_seg.core.classes.class_index_or_absent`).
"""

from __future__ import annotations

import numpy as np

#: LiDAR returns of this class are reflections and are left out of the map; the class
#: comes from stereo points fitted with a plane instead.
WATER = "water"


def keep_map_classes(probs: np.ndarray, map_classes: np.ndarray) -> tuple[np.ndarray, int]:
    """Class probabilities of LiDAR points restricted to the classes a map may hold.

    A LiDAR return is a surface, so a class the map cannot hold (``map: false`` in the
    ontology: sky) is never its class; where the camera's pixel says so (a branch against
    the sky, a boundary blurred by the model) the pixel is wrong for the point. A point
    whose most likely class is such a class keeps its geometry but carries no class (its row
    becomes NaN: a hit only); the others are renormalised over the classes the map may hold.

    Args:
        probs: (N, C) float32 probabilities (NaN rows: no camera measured the point);
            modified in place.
        map_classes: (C,) bool, :attr:`~fewshot_seg.core.ontology.Ontology.map_classes`.

    Returns:
        ``(probs, dropped)``: the same array, and how many measured points lost their class.
    """
    if map_classes.all() or not len(probs):
        return probs, 0
    measured = np.isfinite(probs).all(axis=1)
    off = measured & ~map_classes[np.nan_to_num(probs, nan=-1.0).argmax(axis=1)]
    kept = probs[:, map_classes]
    with np.errstate(invalid="ignore", divide="ignore"):
        probs[:, map_classes] = kept / kept.sum(axis=1, keepdims=True)
    probs[:, ~map_classes] = 0.0
    probs[off | ~measured] = np.nan
    return probs, int(off.sum())
