"""``log.yaml``: the ontology and every sensor's calibration of a log folder.

The file's schema (:class:`LogYaml`, on :class:`fewshot_seg.core.schema.Schema`: unknown
keys are errors, every error names the file and the key path) and its runtime form
(:class:`LogCalibration`, with :class:`~fewshot_seg.core.geometry.CameraModel` objects and
numpy transforms). Reading and writing both go through the schema, so a writer cannot write
a ``log.yaml`` the reader refuses. See docs/formats.md ("The robot log")::

    ontology: offroad6
    cameras:
      front: {width: 640, height: 480, K: [fx, fy, cx, cy], dist: [k1, k2, p1, p2, k3],
              T_vehicle_camera: [[...4 numbers], x4]}
    lidars:
      top: {T_vehicle_lidar: [[...4 numbers], x4]}
    lidar_labels: {ontology: rellis, remap: rellis}   # with lidar_labels/
    camera_labels: {ontology: ours10, remap: ours10}  # optional
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
import pydantic

from fewshot_seg.core.configs import read_yaml_mapping, resolve_beside
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import CameraModel, check_rigid
from fewshot_seg.core.schema import Name, Schema, null_as, validate
from fewshot_seg.formats.logs.point_labels import PointLabelSpec

__all__ = [
    "CAMERA_LABELS_KEY",
    "CameraEntry",
    "LidarEntry",
    "LogCalibration",
    "LogYaml",
    "RigidTransform",
    "read_calibration",
]

CAMERA_LABELS_KEY = "camera_labels"


def _rigid(value: list[list[float]]) -> list[list[float]]:
    """A 4x4 rigid transform (rows), or a ValueError saying what is wrong with it."""
    try:
        check_rigid(value, "", "transform")
    except FewshotError as exc:
        raise ValueError(exc.message.removeprefix("transform: ")) from None
    return value


def _finite(values: list[float]) -> list[float]:
    if not np.isfinite(values).all():
        raise ValueError("values must be finite")
    return values


#: A 4x4 rigid transform as four rows of four numbers (rotation orthonormal, det +1, last
#: row 0 0 0 1); metres for the translation.
RigidTransform = Annotated[list[list[float]], pydantic.AfterValidator(_rigid)]


class CameraEntry(Schema):
    """One camera of ``log.yaml``: image size, pinhole intrinsics, distortion, pose.

    Attributes:
        width: image width (pixels).
        height: image height (pixels).
        K: ``[fx, fy, cx, cy]`` (pixels), fx, fy > 0.
        dist: OpenCV ``[k1, k2, p1, p2, k3]`` (plumb_bob); zeros when left out.
        T_vehicle_camera: the camera's pose in the vehicle frame (OpenCV axes: x right,
            y down, z forward), 4x4 rows, metres.
    """

    width: Annotated[int, pydantic.Field(gt=0)]
    height: Annotated[int, pydantic.Field(gt=0)]
    K: Annotated[
        list[float], pydantic.Field(min_length=4, max_length=4), pydantic.AfterValidator(_finite)
    ]
    dist: Annotated[
        list[float], pydantic.Field(min_length=5, max_length=5), pydantic.AfterValidator(_finite)
    ] = [0.0] * 5
    T_vehicle_camera: RigidTransform

    @pydantic.field_validator("K")
    @classmethod
    def _focal_lengths(cls, K: list[float]) -> list[float]:
        if K[0] <= 0 or K[1] <= 0:
            raise ValueError("K must be [fx, fy, cx, cy] with fx, fy > 0")
        return K

    def model(self, name: str) -> CameraModel:
        """The runtime :class:`CameraModel` of this entry, named ``name``."""
        fx, fy, cx, cy = self.K
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
        return CameraModel(
            name,
            self.width,
            self.height,
            K,
            np.asarray(self.dist, dtype=np.float64),
            np.asarray(self.T_vehicle_camera, dtype=np.float64),
        )


class LidarEntry(Schema):
    """One lidar of ``log.yaml``.

    Attributes:
        T_vehicle_lidar: the lidar's pose in the vehicle frame, 4x4 rows, metres.
    """

    T_vehicle_lidar: RigidTransform


class LogYaml(Schema):
    """The ``log.yaml`` file: what :func:`read_calibration` accepts, key by key.

    Attributes:
        ontology: name (``offroad6``) or path of the ontology of the log's semantics and of
            the map built from it.
        cameras: camera name -> entry, in the file's order (may be empty).
        lidars: lidar name -> entry, in the file's order (at least one).
        lidar_labels: the ontology and remap of ``lidar_labels/`` (required with it).
        camera_labels: the ontology and remap of ``labels/``; absent: the log's ontology.
    """

    ontology: Name
    cameras: dict[str, CameraEntry] = {}
    lidars: dict[str, LidarEntry]
    lidar_labels: PointLabelSpec | None = None
    camera_labels: PointLabelSpec | None = None

    _empty_section = null_as(dict, "cameras", "lidars")

    @pydantic.field_validator("lidars")
    @classmethod
    def _some_lidar(cls, value: dict[str, LidarEntry]) -> dict[str, LidarEntry]:
        if not value:
            raise ValueError("no lidars: a log needs at least one")
        return value


def _camera_yaml(camera: CameraModel) -> dict[str, Any]:
    """The ``log.yaml`` entry of a runtime camera (K as ``[fx, fy, cx, cy]``)."""
    K = np.asarray(camera.K, dtype=np.float64)
    return {
        "width": int(camera.width),
        "height": int(camera.height),
        "K": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
        "dist": [float(v) for v in camera.dist],
        "T_vehicle_camera": np.asarray(camera.T_vehicle_camera, dtype=np.float64).tolist(),
    }


@dataclass(frozen=True)
class LogCalibration:
    """``log.yaml`` at run time: the ontology name and every sensor's calibration.

    Attributes:
        ontology: ontology name or path (``offroad6``).
        cameras: camera name -> :class:`CameraModel`, in the file's order.
        lidars: lidar name -> (4, 4) float64 ``T_vehicle_lidar``.
        lidar_labels: the ontology (and remap) of ``lidar_labels/``; None without labels.
        camera_labels: the ontology (and remap to ``ontology``) of ``labels/``; None when
            the camera labels (if any) are in the log's ontology.
    """

    ontology: str
    cameras: dict[str, CameraModel] = field(default_factory=dict)
    lidars: dict[str, np.ndarray] = field(default_factory=dict)
    lidar_labels: PointLabelSpec | None = None
    camera_labels: PointLabelSpec | None = None

    def to_schema(self, where: str | os.PathLike[str] = "log.yaml") -> LogYaml:
        """The file form, validated: a calibration no reader would accept fails here.

        Raises:
            FewshotError: at ``where``, naming the key path (a transform from a converter's
                input that is not rigid, say).
        """
        raw = {
            "ontology": self.ontology,
            "cameras": {name: _camera_yaml(cam) for name, cam in self.cameras.items()},
            "lidars": {
                name: {"T_vehicle_lidar": np.asarray(T, dtype=np.float64).tolist()}
                for name, T in self.lidars.items()
            },
            "lidar_labels": self.lidar_labels,
            "camera_labels": self.camera_labels,
        }
        return validate(LogYaml, raw, where)

    def to_dict(self, where: str | os.PathLike[str] = "log.yaml") -> dict[str, Any]:
        """The YAML form of ``log.yaml`` (keys in the schema's order, absent labels left out).

        Raises:
            FewshotError: at ``where``, as :meth:`to_schema`.
        """
        return self.to_schema(where).model_dump(exclude_none=True)

    @classmethod
    def from_schema(cls, data: LogYaml) -> LogCalibration:
        """The runtime form of a validated ``log.yaml``."""
        return cls(
            data.ontology,
            {name: entry.model(name) for name, entry in data.cameras.items()},
            {
                name: np.asarray(entry.T_vehicle_lidar, dtype=np.float64)
                for name, entry in data.lidars.items()
            },
            data.lidar_labels,
            data.camera_labels,
        )


def read_calibration(path: str | os.PathLike[str]) -> LogCalibration:
    """Read and validate ``log.yaml``.

    An ontology or remap it names by a relative path (``configs/ontologies/mine.yaml``, as
    the converters copy them into the log) is looked up beside ``log.yaml`` first, then from
    the working folder; the calibration holds the path found.

    Raises:
        FewshotError: at ``path``: malformed YAML, an unknown key, a camera without K, a
            transform that is not rigid, no lidars (the message names the key path).
    """
    calibration = LogCalibration.from_schema(validate(LogYaml, read_yaml_mapping(path), path))
    lidar, camera = calibration.lidar_labels, calibration.camera_labels
    return dataclasses.replace(
        calibration,
        ontology=resolve_beside(calibration.ontology, path),
        lidar_labels=None if lidar is None else lidar.beside(path),
        camera_labels=None if camera is None else camera.beside(path),
    )
