"""ROS 1 and ROS 2 bags written with rosbags' own writers, from a log folder or from messages.

The bag tests (``fewshot convert-log bag``, events from bags) build their inputs with these;
rosbags must be installed (the ``ros`` extra): import this module after
``pytest.importorskip("rosbags")``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fewshot_seg.core.geometry import quaternion_from_transform
from fewshot_seg.formats.images import read_rgb
from fewshot_seg.formats.logs import LogFolder, read_scan


class BagBuilder:
    """Messages of one ROS distribution's typestore, written through rosbags' writers."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # not in rosbags' noetic store
            self.ts.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        self.T = self.ts.types

    def header(self, stamp: int, frame: str):
        time = self.T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def transform(self, matrix: np.ndarray):
        q = quaternion_from_transform(matrix)
        t = matrix[:3, 3]
        return self.T["geometry_msgs/msg/Transform"](
            translation=self.T["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
            rotation=self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def cloud(self, stamp: int, frame: str, scan: np.ndarray):
        # A padded layout (x y z intensity ring, 24-byte points) to exercise the dtype.
        PF = self.T["sensor_msgs/msg/PointField"]
        fields = [
            PF(name=n, offset=o, datatype=7, count=1)
            for n, o in (("x", 0), ("y", 4), ("z", 8), ("intensity", 16))
        ]
        fields.append(PF(name="ring", offset=20, datatype=4, count=1))
        rec = np.zeros(
            len(scan),
            dtype=np.dtype(
                {
                    "names": ["x", "y", "z", "intensity", "ring"],
                    "formats": ["<f4", "<f4", "<f4", "<f4", "<u2"],
                    "offsets": [0, 4, 8, 16, 20],
                    "itemsize": 24,
                }
            ),
        )
        for i, n in enumerate(("x", "y", "z", "intensity")):
            rec[n] = scan[:, i]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp, frame),
            height=1,
            width=len(scan),
            fields=fields,
            is_bigendian=False,
            point_step=24,
            row_step=24 * len(scan),
            data=np.frombuffer(rec.tobytes(), np.uint8),
            is_dense=True,
        )

    def image(self, stamp: int, frame: str, path: Path):
        if self.ros1:  # CompressedImage: the PNG bytes as they are
            return self.T["sensor_msgs/msg/CompressedImage"](
                header=self.header(stamp, frame),
                format="png",
                data=np.frombuffer(path.read_bytes(), np.uint8),
            )
        rgb = read_rgb(path)
        bgr = np.ascontiguousarray(rgb[..., ::-1])
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(stamp, frame),
            height=rgb.shape[0],
            width=rgb.shape[1],
            encoding="bgr8",
            is_bigendian=0,
            step=rgb.shape[1] * 3,
            data=bgr.reshape(-1),
        )

    def info(self, stamp: int, frame: str, cam):
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        k = cam.K.reshape(-1)
        keys = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = dict(
            zip(
                keys,
                (
                    np.asarray(cam.dist, float),
                    k,
                    np.eye(3).reshape(-1),
                    np.c_[cam.K, np.zeros(3)].reshape(-1),
                ),
                strict=True,
            )
        )
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp, frame),
            height=cam.height,
            width=cam.width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **values,
        )

    def odometry(self, stamp: int, T: np.ndarray):
        q = quaternion_from_transform(T)
        pose = self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        twist = self.T["geometry_msgs/msg/Twist"](
            linear=self.T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=self.T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        )
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(stamp, "odom"),
            child_frame_id="base_link",
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=np.zeros(36)
            ),
        )

    def tf_static(self, stamp: int, edges: dict[str, np.ndarray]):
        TS = self.T["geometry_msgs/msg/TransformStamped"]
        return self.T["tf2_msgs/msg/TFMessage"](
            transforms=[
                TS(
                    header=self.header(stamp, "base_link"),
                    child_frame_id=child,
                    transform=self.transform(T),
                )
                for child, T in edges.items()
            ]
        )


def write_bag(log_path: Path, bag: Path, ros1: bool) -> Path:
    """Write a log folder's scans, images, camera infos, extrinsics and poses to a bag."""
    b = BagBuilder(ros1)
    log = LogFolder(log_path)
    cal = log.calibration
    messages: list[tuple[str, str, int, object]] = []
    t0 = int(log.poses.stamps[0])
    edges = {f"{n}_link": T for n, T in cal.lidars.items()}
    edges.update({f"{n}_optical": c.T_vehicle_camera for n, c in cal.cameras.items()})
    messages.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0, b.tf_static(t0, edges)))
    for stamp, xyz, quat in zip(
        log.poses.stamps, log.poses.translations, log.poses.quaternions, strict=True
    ):
        T = np.eye(4)
        from scipy.spatial.transform import Rotation

        T[:3, :3], T[:3, 3] = Rotation.from_quat(quat).as_matrix(), xyz
        messages.append(("/odom", "nav_msgs/msg/Odometry", int(stamp), b.odometry(int(stamp), T)))
    for scan in log.iter_scans():
        messages.append(
            (
                f"/{scan.lidar}/points",
                "sensor_msgs/msg/PointCloud2",
                scan.stamp,
                b.cloud(scan.stamp, f"{scan.lidar}_link", read_scan(scan.path)),
            )
        )
    for name, cam in cal.cameras.items():
        for stamp in log.cameras[name].stamps:
            stamp = int(stamp)
            kind = "CompressedImage" if ros1 else "Image"
            messages.append(
                (
                    f"/{name}/image",
                    f"sensor_msgs/msg/{kind}",
                    stamp,
                    b.image(stamp, f"{name}_optical", log.image_path(name, stamp)),
                )
            )
            messages.append(
                (
                    f"/{name}/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    stamp,
                    b.info(stamp, f"{name}_optical", cam),
                )
            )
    return write_messages(bag, messages, b)


def write_messages(bag: Path, messages: list[tuple], b: BagBuilder) -> Path:
    """Write (topic, msgtype, stamp_ns, msg) messages.

    In time order, as a ROS 1 bag or a ROS 2 bag folder (as ``b`` was built for).
    """
    messages = sorted(messages, key=lambda m: m[2])
    if b.ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(bag)
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(bag, version=9)
    connections = {}
    with writer:
        for topic, msgtype, stamp, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=b.ts)
            serialize = b.ts.serialize_ros1 if b.ros1 else b.ts.serialize_cdr
            writer.write(connections[topic], stamp, serialize(msg, msgtype))
    return bag
