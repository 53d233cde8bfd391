"""ROS 1 / ROS 2 bags -> log folder (`fewshot convert-log bag BAG... DST --topics T.yaml`).

Bags are read with the ``rosbags`` library (``AnyReader``: ROS 1 ``.bag`` files and ROS 2
bag folders, sqlite3 ``.db3`` or ``.mcap``), in time order across every bag given. The topics
YAML (schema: :mod:`fewshot_seg.formats.logs.topics`; example:
``configs/mapping/topics_example.yaml``) names what to read:

- ``lidars: {name: {topic}}``: sensor_msgs/PointCloud2. Points are decoded through a numpy
  dtype built from the message's fields (offsets, types, endianness, point_step padding),
  never point by point; non-finite points become all-zero rows (KITTI no-returns).
- ``cameras: {name: {image, info}}``: sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or
  CompressedImage (JPEG / PNG bytes kept as they are), and the CameraInfo giving K and the
  plumb_bob distortion.
- ``/tf_static`` (``tf_static:`` to rename it) gives every sensor's extrinsics from its
  messages' ``frame_id``; a lidar or camera entry may instead give ``T_vehicle_<kind>``.
- ``pose: {odometry: TOPIC}`` (nav_msgs/Odometry) or ``pose: {tf: TOPIC, parent: odom}``
  (the ``parent -> vehicle_frame`` transforms on /tf): the vehicle pose.
- ``events: {name: {topic}}`` (optional): every message on the topic is an event at its header
  stamp (the bag's receive time for a message without a header); a std_msgs/Bool counts only
  on its rising edges (``data`` true after false or nothing), as an autonomy-disengaged flag
  is published at a rate. Written to ``events/<name>.csv`` (e.g. ``interventions``).
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fewshot_seg.core.atomic import refuse_output_inside_inputs
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.geometry import (
    CameraModel,
    invert_transform,
    quaternion_from_transform,
    transform_from_quaternion,
)
from fewshot_seg.formats.logs.log_yaml import LogCalibration
from fewshot_seg.formats.logs.topics import CameraTopics, LidarTopic, TopicsConfig, read_topics
from fewshot_seg.formats.logs.writer import LogWriter

# sensor_msgs/PointField datatype -> numpy type.
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
IMAGE_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
BOOL_TYPE = "std_msgs/msg/Bool"


def stamp_ns(header: Any) -> int:
    """A message header's stamp in nanoseconds."""
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def pointcloud2_dtype(msg: Any) -> np.dtype:
    """The numpy structured dtype of one point of a sensor_msgs/PointCloud2."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in POINT_FIELD_TYPES:
            raise ValueError(f"field {f.name}: unknown PointField datatype {f.datatype}")
        base = order + POINT_FIELD_TYPES[f.datatype]
        names.append(f.name)
        formats.append(base if f.count <= 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )


def pointcloud2_to_xyzi(msg: Any) -> np.ndarray:
    """sensor_msgs/PointCloud2 -> (N, 4) float32 x, y, z, intensity (0 when absent).

    Rows with a non-finite coordinate become all-zero rows (a no-return in KITTI layout).
    """
    dtype = pointcloud2_dtype(msg)
    names = dtype.names or ()
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise ValueError(f"PointCloud2 without fields {', '.join(missing)}")
    data = np.asarray(msg.data, dtype=np.uint8)
    width, height = int(msg.width), int(msg.height)
    if msg.row_step != width * msg.point_step:  # rows padded: drop the padding
        data = data.reshape(height, msg.row_step)[:, : width * msg.point_step]
    cloud = np.frombuffer(np.ascontiguousarray(data).tobytes(), dtype=dtype, count=width * height)
    out = np.zeros((len(cloud), 4), dtype=np.float32)
    for i, name in enumerate(("x", "y", "z")):
        out[:, i] = cloud[name]
    if "intensity" in names:
        out[:, 3] = cloud["intensity"]
    out[~np.isfinite(out[:, :3]).all(axis=1)] = 0
    return out


def image_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) uint8 RGB."""
    channels = IMAGE_CHANNELS.get(msg.encoding)
    if channels is None:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = data[:, : msg.width * channels].reshape(msg.height, msg.width, channels)
    if msg.encoding.startswith("bgr"):
        pixels = pixels[..., 2::-1]
    elif channels == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    return np.ascontiguousarray(pixels[..., :3])


def camera_info(msg: Any, where: str, camera: str) -> tuple[np.ndarray, np.ndarray, int, int]:
    """sensor_msgs/CameraInfo (ROS 1 ``K``/``D`` or ROS 2 ``k``/``d``) -> K, dist, W, H."""
    K = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(3, 3)
    D = np.asarray(getattr(msg, "d", getattr(msg, "D", [])), dtype=np.float64)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.isfinite(K).all():
        raise FewshotError(where, f"camera {camera}: CameraInfo has no valid K")
    model = msg.distortion_model or "plumb_bob"
    if len(D) and model not in ("plumb_bob", "rational_polynomial"):
        raise FewshotError(where, f"camera {camera}: unsupported distortion {model!r}")
    dist = np.zeros(5)
    dist[: min(5, len(D))] = D[:5]
    if len(D) > 5 and np.any(D[5:] != 0):
        raise FewshotError(where, f"camera {camera}: rational_polynomial k4-k6 are not supported")
    return K, dist, int(msg.width), int(msg.height)


def transform_msg(transform: Any) -> np.ndarray:
    """geometry_msgs/Transform -> 4x4."""
    t, q = transform.translation, transform.rotation
    return transform_from_quaternion(np.array([q.x, q.y, q.z, q.w]), np.array([t.x, t.y, t.z]))


class FrameTree:
    """Static transforms (parent -> child) with look-up along any chain."""

    def __init__(self) -> None:
        self.edges: dict[str, list[tuple[str, np.ndarray]]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        """Record the static transform ``parent -> child`` (both directions)."""
        self.edges.setdefault(parent, []).append((child, T_parent_child))
        self.edges.setdefault(child, []).append((parent, invert_transform(T_parent_child)))

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """T_target_source (maps coordinates in ``source`` into ``target``), or None."""
        if target == source:
            return np.eye(4)
        queue, seen = deque([(target, np.eye(4))]), {target}
        while queue:
            frame, T = queue.popleft()
            for nxt, T_step in self.edges.get(frame, []):
                if nxt in seen:
                    continue
                if nxt == source:
                    found: np.ndarray = T @ T_step
                    return found
                seen.add(nxt)
                queue.append((nxt, T @ T_step))
        return None


@dataclass
class _Sensor:
    frame_id: str | None = None
    count: int = 0
    info: tuple[Any, ...] | None = None
    extrinsic: np.ndarray | None = None


def event_stamp(msg: Any, received_ns: int) -> int:
    """When an event message happened: its header stamp, else the bag's receive time (ns)."""
    header = getattr(msg, "header", None)
    if header is not None and hasattr(header, "stamp"):
        return stamp_ns(header)
    return int(received_ns)


def convert_bags(
    bags: list[Path],
    dst: str | os.PathLike[str],
    topics: str | os.PathLike[str],
    *,
    overwrite: bool = False,
) -> str:
    """Convert bags into a log folder; returns a one-line summary.

    Raises:
        FewshotError: unreadable bags, topics missing from them, a camera without CameraInfo,
            a sensor frame with no static transform, undecodable messages.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    for bag in bags:
        if not Path(bag).exists():
            raise FewshotError(bag, "no such bag")
    refuse_output_inside_inputs(dst, [*bags, topics])
    cfg = read_topics(topics)
    try:
        reader = AnyReader([Path(b) for b in bags])
        reader.open()
    except (AnyReaderError, OSError, ValueError) as exc:
        raise FewshotError(bags[0], f"not a readable ROS bag: {exc}") from None
    try:
        return _convert(reader, cfg, bags, Path(dst), overwrite=overwrite)
    finally:
        reader.close()


class _Conversion:
    """The state of one bag conversion: the frame tree, the sensors seen, poses, events.

    Each message kind has its handler (``_on_<kind>``); sensor messages are written into
    the log as they come, so memory stays bounded however long the bags.
    """

    def __init__(self, cfg: TopicsConfig, log: LogWriter) -> None:
        self.cfg, self.log = cfg, log
        self.tree = FrameTree()
        self.sensors = {("lidar", n): _Sensor() for n in cfg.lidars}
        self.sensors.update({("camera", n): _Sensor() for n in cfg.cameras})
        self.poses: list[tuple[int, np.ndarray, str]] = []
        self.events: dict[str, list[int]] = {name: [] for name in cfg.events}
        self.flag: dict[str, bool] = {}  # last value of each Bool event topic (rising edges)

    def handle(self, kind: str, name: str, msg: Any, msgtype: str, received: int) -> None:
        """Take one deserialised message of ``kind`` (for sensor or event ``name``)."""
        getattr(self, f"_on_{kind}")(name, msg, msgtype, received)

    def _on_tf_static(self, _name: str, msg: Any, _msgtype: str, _received: int) -> None:
        for tf in msg.transforms:
            self.tree.add(tf.header.frame_id, tf.child_frame_id, transform_msg(tf.transform))

    def _on_tf(self, _name: str, msg: Any, _msgtype: str, _received: int) -> None:
        vehicle = self.cfg.vehicle_frame
        for tf in msg.transforms:
            if tf.header.frame_id == self.cfg.pose.parent and tf.child_frame_id == vehicle:
                self.poses.append((stamp_ns(tf.header), transform_msg(tf.transform), vehicle))

    def _on_odometry(self, _name: str, msg: Any, _msgtype: str, _received: int) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        T = transform_from_quaternion(np.array([q.x, q.y, q.z, q.w]), np.array([p.x, p.y, p.z]))
        self.poses.append((stamp_ns(msg.header), T, msg.child_frame_id or self.cfg.vehicle_frame))

    def _on_lidar(self, name: str, msg: Any, _msgtype: str, _received: int) -> None:
        sensor = self.sensors[("lidar", name)]
        sensor.frame_id = sensor.frame_id or msg.header.frame_id
        self.log.write_scan(name, stamp_ns(msg.header), pointcloud2_to_xyzi(msg))
        sensor.count += 1

    def _on_image(self, name: str, msg: Any, msgtype: str, _received: int) -> None:
        sensor = self.sensors[("camera", name)]
        sensor.frame_id = sensor.frame_id or msg.header.frame_id
        stamp = stamp_ns(msg.header)
        if msgtype.endswith("CompressedImage"):
            suffix = ".png" if "png" in msg.format.lower() else ".jpg"
            self.log.write_image_bytes(name, stamp, bytes(msg.data), suffix=suffix)
        else:
            self.log.write_image(name, stamp, image_to_rgb(msg))
        sensor.count += 1

    def _on_info(self, name: str, msg: Any, _msgtype: str, _received: int) -> None:
        sensor = self.sensors[("camera", name)]
        if sensor.info is None:
            sensor.info = camera_info(msg, self.cfg.path, name)
            sensor.frame_id = sensor.frame_id or msg.header.frame_id

    def _on_event(self, name: str, msg: Any, msgtype: str, received: int) -> None:
        if msgtype == BOOL_TYPE:
            value, before = bool(msg.data), self.flag.get(name, False)
            self.flag[name] = value
            if not value or before:
                return
        self.events[name].append(event_stamp(msg, received))

    def finish(self, where: Path) -> str:
        """Calibration, poses (in the vehicle frame) and events into the log; the summary."""
        cfg, log = self.cfg, self.log
        # An ontology given by path is copied into the log, so that the log reads anywhere.
        ontology = log.config_reference("ontologies", cfg.ontology, cfg.path)
        log.calibration = _calibration(cfg, self.tree, self.sensors, ontology)
        for stamp, T, child in self.poses:
            if child != cfg.vehicle_frame:
                T_child_vehicle = self.tree.lookup(child, cfg.vehicle_frame)
                if T_child_vehicle is None:
                    raise FewshotError(
                        cfg.path,
                        f"no static transform {child} -> {cfg.vehicle_frame} for the odometry",
                    )
                T = T @ T_child_vehicle
            log.add_pose(stamp, T[:3, 3], quaternion_from_transform(T))
        for name, stamps in self.events.items():
            if any(stamp < 0 for stamp in stamps):
                raise FewshotError(where, f"{cfg.events[name]}: a message stamped before 1970")
            # Written even when empty: the log then says "none happened", not "not recorded".
            log.write_events(name, np.array(stamps, dtype=np.int64))
        scans = sum(s.count for (k, _), s in self.sensors.items() if k == "lidar")
        images = sum(s.count for (k, _), s in self.sensors.items() if k == "camera")
        summary = f"{scans} scans, {images} images, {len(self.poses)} poses"
        for name, stamps in self.events.items():
            summary += f", {len(set(stamps))} {name}"
        return summary


def _convert(
    reader: Any, cfg: TopicsConfig, bags: list[Path], dst: Path, *, overwrite: bool
) -> str:
    """Read every message of the configured topics, in time order, into a log at ``dst``."""
    present = {c.topic for c in reader.connections}
    for topic, (kind, name) in cfg.topics.items():
        if topic not in present and kind != "tf_static":
            raise FewshotError(cfg.path, f"topic {topic} ({kind} {name}) is in none of the bags")
    connections = [c for c in reader.connections if c.topic in cfg.topics]
    with LogWriter(dst, overwrite=overwrite) as log:
        conversion = _Conversion(cfg, log)
        for connection, received, raw in reader.messages(connections=connections):
            kind, name = cfg.topics[connection.topic]
            try:
                msg = reader.deserialize(raw, connection.msgtype)
            except Exception as exc:  # rosbags raises several types for corrupt data
                raise FewshotError(bags[0], f"cannot decode {connection.topic}: {exc}") from None
            try:
                conversion.handle(kind, name, msg, connection.msgtype, received)
            except (ValueError, AttributeError) as exc:
                raise FewshotError(bags[0], f"{connection.topic}: {exc}") from None
        summary = conversion.finish(bags[0])
    return summary


def _calibration(
    cfg: TopicsConfig, tree: FrameTree, sensors: dict[tuple[str, str], _Sensor], ontology: str
) -> LogCalibration:
    def extrinsic(kind: str, name: str, entry: LidarTopic | CameraTopics) -> np.ndarray:
        key = f"T_vehicle_{kind}"
        given = getattr(entry, key)
        if given is not None:
            return np.asarray(given, dtype=np.float64)
        frame = sensors[(kind, name)].frame_id
        if frame is None:
            raise FewshotError(cfg.path, f"{kind} {name}: no messages, so no frame_id")
        T = tree.lookup(cfg.vehicle_frame, frame)
        if T is None:
            raise FewshotError(
                cfg.path,
                f"{kind} {name}: no static transform {cfg.vehicle_frame} -> {frame} on "
                f"{cfg.tf_static} (or give {key})",
            )
        return T

    lidars = {n: extrinsic("lidar", n, e) for n, e in cfg.lidars.items()}
    cameras = {}
    for name, entry in cfg.cameras.items():
        info = sensors[("camera", name)].info
        if info is None:
            raise FewshotError(cfg.path, f"camera {name}: no CameraInfo on {entry.info}, so no K")
        K, dist, width, height = info
        cameras[name] = CameraModel(name, width, height, K, dist, extrinsic("camera", name, entry))
    return LogCalibration(ontology, cameras, lidars)
