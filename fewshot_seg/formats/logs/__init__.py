"""Robot logs: the log folder (read and written here) and the converters into it.

Converters read ROS bags, RELLIS-3D and SemanticKITTI-style sequences.

- :mod:`~fewshot_seg.formats.logs.folder`: :class:`LogFolder` and the ``read_*`` functions;
- :mod:`~fewshot_seg.formats.logs.writer`: :class:`LogWriter`, the one writer of a log;
- :mod:`~fewshot_seg.formats.logs.log_yaml`: ``log.yaml`` (its schema and
  :class:`LogCalibration`);
- :mod:`~fewshot_seg.formats.logs.events`: ``events/<name>.csv``;
- :mod:`~fewshot_seg.formats.logs.point_labels`: ``lidar_labels/`` (SemanticKITTI encoding);
- :mod:`~fewshot_seg.formats.logs.layout`: the names of the folder's entries;
- converters: :mod:`~fewshot_seg.formats.logs.bag` (with the topics schema),
  :mod:`~fewshot_seg.formats.logs.kitti`, :mod:`~fewshot_seg.formats.logs.rellis`.

The contract is docs/formats.md ("The robot log").
"""

from fewshot_seg.formats.logs.events import read_events, write_events
from fewshot_seg.formats.logs.folder import (
    LogFolder,
    ScanRef,
    SensorStream,
    read_poses,
    read_scan,
    read_semantics,
    read_stereo,
)
from fewshot_seg.formats.logs.log_yaml import LogCalibration, LogYaml, read_calibration
from fewshot_seg.formats.logs.point_labels import PointLabelSpec, read_point_labels
from fewshot_seg.formats.logs.writer import LogWriter

__all__ = [
    "LogCalibration",
    "LogFolder",
    "LogWriter",
    "LogYaml",
    "PointLabelSpec",
    "ScanRef",
    "SensorStream",
    "read_calibration",
    "read_events",
    "read_point_labels",
    "read_poses",
    "read_scan",
    "read_semantics",
    "read_stereo",
    "write_events",
]
