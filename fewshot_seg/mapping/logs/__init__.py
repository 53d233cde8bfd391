"""Robot logs: the log folder (DESIGN section 8) and converters into it (ROS bags, RELLIS-3D)."""

from fewshot_seg.mapping.logs.folder import (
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

__all__ = [
    "LogCalibration",
    "LogFolder",
    "LogWriter",
    "ScanRef",
    "read_calibration",
    "read_poses",
    "read_scan",
    "read_semantics",
    "read_stereo",
]
