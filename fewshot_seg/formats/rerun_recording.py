"""``fewshot map --rerun``: the map's voxels as a Rerun recording (``.rrd``)."""

from __future__ import annotations

import os

import numpy as np

from fewshot_seg.core.atomic import atomic_path
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import Ontology
from fewshot_seg.formats.map_folder import class_colours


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
            ),
            static=True,
        )
        recording.log(
            "map/voxels",
            rr.Points3D(
                np.asarray(centres, np.float32),
                colors=class_colours(cls, ontology),
                class_ids=np.asarray(cls, np.int32),
                radii=voxel_size / 2,
            ),
            static=True,
        )
        recording.flush()
        recording.disconnect()
