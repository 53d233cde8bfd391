"""Camera projection of LiDAR points into the cameras' semantic frames.

Each world point takes the class probabilities of the pixel it falls on, in the camera
frame nearest its scan.

The one place where ``fewshot map`` and ``fewshot map-eval --truth lidar-labels`` place a
point in an image, so that the evaluation sees each point's class exactly as the map did.
The frame formats are those of ``docs/formats.md`` ("The robot log").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fewshot_seg.core.geometry import (
    CameraModel,
    invert_transform,
    project_to_pixels,
    sample_semantics,
)

if TYPE_CHECKING:
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.mapping.semantics import ModelSemantics, PrecomputedSemantics


class CameraProjector:
    """Class probabilities for world points from the cameras' semantic frames.

    Attributes:
        log: the log folder (calibration, pose track).
        source: the semantic frames (the log's ``semantics/`` or a model's predictions).
        num_classes: C, the classes of the map's ontology.
        cameras: the calibrated cameras that ``source`` has frames of, in ``log.yaml``
            order: a point takes its class from the first one that measures it.
    """

    def __init__(
        self,
        log: LogFolder,
        source: PrecomputedSemantics | ModelSemantics,
        num_classes: int,
    ) -> None:
        self.log = log
        self.source = source
        self.num_classes = num_classes
        self.cameras = [c for c in log.calibration.cameras.values() if c.name in source.cameras()]

    def camera_world_pose(
        self, camera: CameraModel, stamp: int, fallback: np.ndarray
    ) -> np.ndarray:
        """(4, 4) float64 world-from-camera transform of ``camera`` at ``stamp`` (ns).

        The vehicle pose is interpolated at the frame's own stamp (a moving vehicle
        projects correctly); ``fallback`` (the scan's (4, 4) world-from-vehicle pose) is
        used when the pose track does not cover that stamp.
        """
        poses = self.log.poses
        T_world_vehicle = poses.at(stamp) if poses.covers(stamp) else fallback
        return T_world_vehicle @ camera.T_vehicle_camera

    def probabilities(
        self, world: np.ndarray, stamp: int, T_world_vehicle: np.ndarray
    ) -> np.ndarray:
        """Class probabilities of world points measured by a scan.

        Args:
            world: (N, 3) float world points (m).
            stamp: the scan's stamp (ns); each camera's nearest frame within the source's
                ``max_dt`` is used.
            T_world_vehicle: (4, 4) the vehicle pose at ``stamp``.

        Returns:
            (N, C) float32 probabilities; rows of points no camera measures are NaN.
        """
        probs = np.full((len(world), self.num_classes), np.nan, dtype=np.float32)
        frames: list[
            tuple[CameraModel, int]
        ] = []  # (camera, stamp of its nearest frame), for the cameras that have one
        for camera in self.cameras:
            nearest = self.source.nearest(camera.name, stamp)
            if nearest is not None:
                frames.append((camera, nearest))
        self.source.prefetch([(c.name, s) for c, s in frames])
        measured = np.zeros(len(world), dtype=np.bool_)
        for camera, frame_stamp in frames:
            sem = self.source.get(camera.name, frame_stamp)
            T_camera_world = invert_transform(
                self.camera_world_pose(camera, frame_stamp, T_world_vehicle)
            )
            index, rows, cols = project_to_pixels(
                world, T_camera_world, camera, (sem.shape[2], sem.shape[1]), skip=measured
            )
            if len(index) == 0:
                continue
            # NaN semantics are no measurement: another camera may still measure the point.
            sample_semantics(sem, index, rows, cols, probs, measured)
            if measured.all():
                break
        return probs
