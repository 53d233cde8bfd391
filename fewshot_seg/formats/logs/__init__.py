"""Robot logs: the log folder and converters into it (ROS bags, RELLIS-3D, SemanticKITTI-style
sequences).
"""

from fewshot_seg.formats.logs.folder import (
    LogCalibration,
    LogFolder,
    LogWriter,
    ScanRef,
    read_calibration,
    read_poses,
    read_scan,
    read_semantics,
    read_stereo,
)
from fewshot_seg.formats.logs.point_labels import read_point_labels

__all__ = [
    "LogCalibration",
    "LogFolder",
    "LogWriter",
    "ScanRef",
    "read_calibration",
    "read_point_labels",
    "read_poses",
    "read_scan",
    "read_semantics",
    "read_stereo",
]
