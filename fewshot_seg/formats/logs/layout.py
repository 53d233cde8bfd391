"""The names of a log folder's entries, for its reader and its writer (one place).

See docs/formats.md ("The robot log") for what each holds.
"""

from __future__ import annotations

from fewshot_seg.formats.logs.events import EVENTS_FOLDER
from fewshot_seg.formats.logs.point_labels import LIDAR_LABELS_FOLDER

__all__ = [
    "CAMERA_FOLDER",
    "CAMERA_LABELS_FOLDER",
    "CONFIGS_FOLDER",
    "FORMAT_ENTRIES",
    "IMAGE_SUFFIXES",
    "LIDAR_FOLDER",
    "LOG_YAML",
    "POSES_CSV",
    "POSE_COLUMNS",
    "SEMANTICS_FOLDER",
    "STEREO_FOLDER",
]

LOG_YAML = "log.yaml"
POSES_CSV = "poses.csv"
#: ``poses.csv``'s columns: stamp (int64 ns), position (m), orientation (qx, qy, qz, qw).
POSE_COLUMNS = ("stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw")
LIDAR_FOLDER = "lidar"
CAMERA_FOLDER = "camera"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
SEMANTICS_FOLDER = "semantics"
STEREO_FOLDER = "stereo"
#: Per-frame camera labels: ``labels/<camera>/<stamp_ns>.png``.
CAMERA_LABELS_FOLDER = "labels"
#: Copies of the ontologies and remaps log.yaml names by path:
#: ``configs/ontologies/<file>.yaml``, ``configs/remaps/<file>.yaml``.
CONFIGS_FOLDER = "configs"
#: The top-level names the log format defines (anything else is a writer's sidecar file).
FORMAT_ENTRIES = frozenset(
    {
        LOG_YAML,
        POSES_CSV,
        LIDAR_FOLDER,
        CAMERA_FOLDER,
        SEMANTICS_FOLDER,
        STEREO_FOLDER,
        EVENTS_FOLDER,
        LIDAR_LABELS_FOLDER,
        CAMERA_LABELS_FOLDER,
        CONFIGS_FOLDER,
    }
)
