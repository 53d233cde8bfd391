"""Camera projection of LiDAR points into the cameras' semantic frames.

Each world point takes the class probabilities of the pixel it falls on, in the camera
frame nearest its scan, when the camera sees it (the occlusion test below).

Occlusion. The LiDAR and the camera do not see the same surfaces: the LiDAR sits higher,
and its beams pass through the gaps of a bush that the camera sees as one surface. A point
the camera cannot see would take the class of whatever hides it: the rock behind a bush
becomes vegetation (or "obstacle" where the model calls the bush so) before the camera has
ever seen it, and the ground under a bush's rim becomes vegetation. So a point is labelled
only where no other point of the same scan lies clearly in front of it in the same image
neighbourhood: the depth (camera z) of each pixel's nearest point is spread over a window
of ``OCCLUSION_WINDOW`` (columns x rows: the point's own row and the one above it), and a
point deeper than that by more than ``OCCLUSION_MARGIN_M + OCCLUSION_MARGIN_REL x depth``
is occluded (its geometry is kept, it carries no class). The window is wide because a
spinning LiDAR's rings run across the image: a point's occluders on the same ring are its
horizontal neighbours, on its row or, seen from a camera below the LiDAR, a row above it
(nearer points of a ring rise in the image). It holds no row below: on open ground the
points below a point are nearer by the ground's own slope in depth (the next ring down at
14 m lies at 11.6 m), which is no occluder. This is the z-buffer test of LiDAR-to-camera
label transfer (a scan's points rendered as a sparse depth image).

The one place where ``fewshot map`` and ``fewshot map-eval --truth lidar-labels`` place a
point in an image, so that the evaluation sees each point's class exactly as the map did.
The frame formats are those of ``docs/formats.md`` ("The robot log").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from fewshot_seg.core.geometry import (
    CameraModel,
    invert_transform,
    project_to_pixels,
    project_to_pixels_depth,
    sample_semantics,
)
from fewshot_seg.core.parallel import compiled_call

if TYPE_CHECKING:
    from fewshot_seg.formats.logs.folder import LogFolder
    from fewshot_seg.mapping.semantics import ModelSemantics, PrecomputedSemantics

#: (columns, rows) of the image neighbourhood an occluder covers (pixels of the semantics):
#: three columns either side, the point's row and the one above.
OCCLUSION_WINDOW = (7, 2)
#: A point this much deeper than the nearest point around it (m, and a share of that
#: depth) is behind it: 2.5 m behind a bush at 10 m is hidden, open ground is not.
OCCLUSION_MARGIN_M = 0.5
OCCLUSION_MARGIN_REL = 0.15


def visible(
    rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, *, size: tuple[int, int]
) -> np.ndarray:
    """Which projected points the camera sees: no nearer point hides them.

    Args:
        rows: (M,) int pixel rows in an image of ``size``.
        cols: (M,) int pixel columns.
        depth: (M,) float depth along the camera's optical axis (m).
        size: (width, height) of the image.

    Returns:
        (M,) bool, False for a point more than the margin (module docstring) behind the
        nearest point within :data:`OCCLUSION_WINDOW` of its pixel.
    """
    import cv2

    width, height = size
    nearest = np.full(height * width, np.inf, np.float32)
    np.minimum.at(nearest, rows * width + cols, depth.astype(np.float32))
    # A min filter over the window (grey erosion): the nearest depth around each pixel. The
    # kernel's anchor is its bottom row's centre, so it covers the rows above the pixel.
    columns, window_rows = OCCLUSION_WINDOW
    kernel = np.ones((window_rows, columns), np.uint8)
    around = cv2.erode(
        nearest.reshape(height, width),
        kernel,
        anchor=(columns // 2, window_rows - 1),
        borderType=cv2.BORDER_REPLICATE,
    )
    front = around[rows, cols]
    return depth <= front + OCCLUSION_MARGIN_M + OCCLUSION_MARGIN_REL * front


@numba.njit(cache=True, nogil=True)
def _seen_unmeasured(index, rows, cols, depth, measured, width, height, occlusion):
    """(M,) bool: projected points not yet measured that the camera sees (:func:`visible`).

    The same test as :func:`visible` in one compiled pass: the nearest depth of each pixel
    (float32), then per point the minimum over its :data:`OCCLUSION_WINDOW` (clipped to the
    image, as OpenCV's replicated border gives), in float32 as numpy computes the margin.
    """
    m = index.shape[0]
    keep = np.empty(m, dtype=np.bool_)
    if not occlusion:
        for k in range(m):
            keep[k] = not measured[index[k]]
        return keep
    nearest = np.full(height * width, np.inf, dtype=np.float32)
    for k in range(m):
        p = rows[k] * width + cols[k]
        d = np.float32(depth[k])
        if d < nearest[p]:
            nearest[p] = d
    half = OCCLUSION_WINDOW[0] // 2
    above = OCCLUSION_WINDOW[1] - 1
    margin = np.float32(OCCLUSION_MARGIN_M)
    rel = np.float32(OCCLUSION_MARGIN_REL)
    for k in range(m):
        if measured[index[k]]:
            keep[k] = False
            continue
        r, c = rows[k], cols[k]
        front = np.float32(np.inf)
        for rr in range(max(r - above, 0), r + 1):
            base = rr * width
            for cc in range(max(c - half, 0), min(c + half, width - 1) + 1):
                front = min(front, nearest[base + cc])
        keep[k] = depth[k] <= (front + margin) + rel * front
    return keep


class CameraProjector:
    """Class probabilities for world points from the cameras' semantic frames.

    Attributes:
        log: the log folder (calibration, pose track).
        source: the semantic frames (the log's ``semantics/`` or a model's predictions).
        num_classes: C, the classes of the map's ontology.
        cameras: the calibrated cameras that ``source`` has frames of, in ``log.yaml``
            order: a point takes its class from the first one that measures it.
        occlusion: points a camera cannot see (:func:`visible`) take no class from it.
    """

    def __init__(
        self,
        log: LogFolder,
        source: PrecomputedSemantics | ModelSemantics,
        num_classes: int,
        *,
        occlusion: bool = True,
    ) -> None:
        self.log = log
        self.source = source
        self.num_classes = num_classes
        self.occlusion = occlusion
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
            size = (sem.shape[2], sem.shape[1])
            if self.occlusion:
                # Every point of the scan in this camera can hide another, measured or not.
                index, rows, cols, depth = project_to_pixels_depth(
                    world, T_camera_world, camera, sem_size=size
                )
                keep = compiled_call(
                    _seen_unmeasured, index, rows, cols, depth, measured, *size, True
                )
                index, rows, cols = index[keep], rows[keep], cols[keep]
            else:
                index, rows, cols = project_to_pixels(
                    world, T_camera_world, camera, sem_size=size, skip=measured
                )
            if len(index) == 0:
                continue
            # NaN semantics are no measurement: another camera may still measure the point.
            sample_semantics(sem, index, rows, cols, probs, measured)
            if measured.all():
                break
        return probs
