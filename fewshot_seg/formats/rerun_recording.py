"""``fewshot map --rerun``: the map's voxels as a Rerun recording (``.rrd``).

One static entity ``map/voxels`` (``Points3D``: the voxel centres, radius half a voxel, each
with its class id and colour) under ``map``'s ``AnnotationContext`` (each class id's name and
colour, as in the ontology). Rerun's class ids are uint16: a voxel without semantics gets
:data:`NO_SEMANTICS_ID`, annotated "no semantics" in grey, not a wrapped -1.
"""

from __future__ import annotations

import os

import numpy as np

from fewshot_seg.core.atomic import atomic_path
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.map_folder import UNSEEN_COLOUR, class_colours

#: The class id of a voxel without semantics (Rerun's class ids are uint16; -1 has none).
NO_SEMANTICS_ID = 65535


def write_rerun(
    path: str | os.PathLike[str],
    centres: np.ndarray,
    cls: np.ndarray,
    *,
    ontology: Ontology,
    voxel_size: float,
) -> None:
    """A Rerun recording (``.rrd``) of the voxel centres with class ids, names and colours.

    Raises:
        FewshotError: rerun-sdk is not installed.
    """
    try:
        import rerun as rr
    except ImportError:
        raise FewshotError("--rerun", "needs rerun-sdk (pip install rerun-sdk)") from None
    recording = rr.RecordingStream("fewshot_map")
    with atomic_path(path) as tmp:
        recording.save(tmp)
        recording.log(
            "map",
            rr.AnnotationContext(
                [
                    (i, name, tuple(int(v) for v in colour))
                    for i, (name, colour) in enumerate(
                        zip(ontology.classes, ontology.colors, strict=True)
                    )
                ]
                + [(NO_SEMANTICS_ID, "no semantics", tuple(int(v) for v in UNSEEN_COLOUR))]
            ),
            static=True,
        )
        recording.log(
            "map/voxels",
            rr.Points3D(
                np.asarray(centres, np.float32),
                colors=class_colours(cls, ontology),
                class_ids=np.where(np.asarray(cls) >= 0, cls, NO_SEMANTICS_ID).astype(np.uint16),
                radii=voxel_size / 2,
            ),
            static=True,
        )
        recording.flush()
        recording.disconnect()
