"""The topics YAML of ``fewshot convert-log bag``: which bag topics become which log files.

One schema (:class:`TopicsYaml`, on :class:`fewshot_seg.core.schema.Schema`): unknown keys
are errors, and every error names the file and the key path; a topic given twice is an
error too. See docs/formats.md ("The topics YAML") and ``configs/mapping/topics_example.yaml``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import pydantic

from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.schema import Name, Schema, null_as, validate
from fewshot_seg.formats.logs.events import EVENT_NAME
from fewshot_seg.formats.logs.log_yaml import RigidTransform

__all__ = [
    "CameraTopics",
    "EventTopic",
    "LidarTopic",
    "PoseTopic",
    "TopicsConfig",
    "TopicsYaml",
    "read_topics",
]


class LidarTopic(Schema):
    """A lidar of the topics YAML.

    Attributes:
        topic: its sensor_msgs/PointCloud2 topic.
        T_vehicle_lidar: its pose in the vehicle frame (4x4 rows, m); None: from /tf_static.
    """

    topic: Name
    T_vehicle_lidar: RigidTransform | None = None


class CameraTopics(Schema):
    """A camera of the topics YAML.

    Attributes:
        image: its sensor_msgs/Image or CompressedImage topic.
        info: its sensor_msgs/CameraInfo topic (K and the plumb_bob distortion).
        T_vehicle_camera: its pose in the vehicle frame (4x4 rows, m, OpenCV axes); None:
            from /tf_static.
    """

    image: Name
    info: Name
    T_vehicle_camera: RigidTransform | None = None


class PoseTopic(Schema):
    """Where the vehicle pose comes from: ``odometry``, or ``tf`` with ``parent``.

    Attributes:
        odometry: a nav_msgs/Odometry topic of the vehicle in the world frame.
        tf: a tf2_msgs/TFMessage topic (``/tf``) carrying ``parent -> vehicle_frame``.
        parent: the world frame of ``tf`` (``odom``, ``map``).
    """

    odometry: Name | None = None
    tf: Name | None = None
    parent: Name | None = None

    @pydantic.model_validator(mode="after")
    def _one_source(self) -> PoseTopic:
        if (self.odometry is None) == (self.tf is None):
            raise ValueError("'pose' needs 'odometry: TOPIC' or 'tf: TOPIC' with 'parent'")
        if self.tf is not None and self.parent is None:
            raise ValueError("'pose: tf' needs 'parent' (the world frame)")
        if self.odometry is not None and self.parent is not None:
            raise ValueError("'parent' goes with 'tf', not with 'odometry'")
        return self


class EventTopic(Schema):
    """An event stream: every message on ``topic`` is an event (a Bool: its rising edges)."""

    topic: Name


class TopicsYaml(Schema):
    """The topics YAML of ``fewshot convert-log bag``, key by key.

    Attributes:
        ontology: the classes the log will be mapped with (``log.yaml``'s ``ontology``).
        vehicle_frame: the frame ``poses.csv`` and every extrinsic are given in.
        tf_static: the static-transform topic the sensor extrinsics are looked up on.
        pose: where the vehicle pose comes from.
        lidars: lidar name -> topic (at least one).
        cameras: camera name -> image and info topics.
        events: event name (letters, digits, ``_``, ``-``) -> topic, written to
            ``events/<name>.csv``.
    """

    ontology: Name = "offroad6"
    vehicle_frame: Name = "base_link"
    tf_static: Name = "/tf_static"
    pose: PoseTopic
    lidars: dict[str, LidarTopic]
    cameras: dict[str, CameraTopics] = {}
    events: dict[str, EventTopic] = {}

    _empty_section = null_as(dict, "cameras")

    @pydantic.field_validator("lidars")
    @classmethod
    def _some_lidar(cls, value: dict[str, LidarTopic]) -> dict[str, LidarTopic]:
        if not value:
            raise ValueError("'lidars' must map names to {topic: ...}")
        return value

    @pydantic.field_validator("events", mode="before")
    @classmethod
    def _event_entries(cls, value: Any) -> Any:
        # Checked before the types so the message says what an event entry is. ``events:``
        # with nothing under it (null) is no events, as before the schema; handled here
        # rather than by ``null_as``, which pydantic would run after this check.
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ValueError("'events' must map names to {topic: ...}")
        for name, entry in value.items():
            if not isinstance(name, str) or not EVENT_NAME.fullmatch(name):
                raise ValueError(f"event name {name!r}: use letters, digits, '_' or '-'")
            if not isinstance(entry, dict) or not isinstance(entry.get("topic"), str):
                raise ValueError(f"event {name}: needs 'topic'")
        return value


@dataclass
class TopicsConfig:
    """The topics YAML, validated, with the table of the topics to read.

    Attributes:
        ontology: ``log.yaml``'s ontology.
        vehicle_frame: the frame of the poses and extrinsics.
        lidars: lidar name -> its entry.
        cameras: camera name -> its entry.
        pose: the pose source.
        tf_static: the static-transform topic.
        events: event name -> topic.
        path: the YAML file (named in errors).
        topics: topic -> (kind, sensor or event name); kinds ``lidar``, ``image``, ``info``,
            ``odometry``, ``tf``, ``tf_static``, ``event``.
    """

    ontology: str
    vehicle_frame: str
    lidars: dict[str, LidarTopic]
    cameras: dict[str, CameraTopics]
    pose: PoseTopic
    tf_static: str = "/tf_static"
    events: dict[str, str] = field(default_factory=dict)
    path: str = ""
    topics: dict[str, tuple[str, str]] = field(default_factory=dict)

    def _add(self, topic: str, kind: str, name: str, key: str) -> None:
        """Enter ``topic`` in the table; a topic read as two things is an error."""
        if topic in self.topics:
            other_kind, other = self.topics[topic]
            raise FewshotError(
                self.path, f"{key}: topic {topic} is already the {other_kind} {other}".strip()
            )
        self.topics[topic] = (kind, name)


def read_topics(path: str | os.PathLike[str]) -> TopicsConfig:
    """Read and validate a topics YAML (schema :class:`TopicsYaml`).

    Raises:
        FewshotError: at ``path``: malformed YAML, an unknown key, a missing topic, a topic
            given twice (the message names the key path).
    """
    where = str(path)
    data = validate(TopicsYaml, read_yaml_mapping(path), where)
    cfg = TopicsConfig(
        ontology=data.ontology,
        vehicle_frame=data.vehicle_frame,
        lidars=data.lidars,
        cameras=data.cameras,
        pose=data.pose,
        tf_static=data.tf_static,
        events={name: entry.topic for name, entry in data.events.items()},
        path=where,
    )
    for name, lidar in data.lidars.items():
        cfg._add(lidar.topic, "lidar", name, f"lidars.{name}.topic")
    for name, camera in data.cameras.items():
        cfg._add(camera.image, "image", name, f"cameras.{name}.image")
        cfg._add(camera.info, "info", name, f"cameras.{name}.info")
    if data.pose.odometry is not None:
        cfg._add(data.pose.odometry, "odometry", "", "pose.odometry")
    else:
        cfg._add(str(data.pose.tf), "tf", "", "pose.tf")
    cfg.topics.setdefault(cfg.tf_static, ("tf_static", ""))
    for name, topic in cfg.events.items():
        cfg._add(topic, "event", name, f"event {name}")
    return cfg
