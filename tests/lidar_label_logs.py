"""Generated sequences with labelled LiDAR scans.

In the RELLIS-3D release layout and the SemanticKITTI layout, for the `map-eval --truth
lidar-labels` tests.

The world is a flat ground (z = 0.2 m) tiled with 2 m x 2 m blocks, each of one RELLIS-3D
class (or SemanticKITTI class, for a sequence with SemanticKITTI's own ids), aligned with the
0.5 m voxel grid: every voxel holds points of one class only, so a
map whose semantics are right everywhere the LiDAR measured scores exactly 100 %. Blocks of
void (ignored by the remap) give unlabelled points and blocks of water give points that the
map leaves out. The vehicle drives along x; the camera looks ahead, pitched down 8 degrees.

"Perfect semantics": each camera frame's label image gives every LiDAR point of its scan the
point's own label at the pixel it projects to (with the projection code of the map), and
every other pixel the label of the nearest such pixel. A camera turned by a few degrees then
reads the labels of neighbouring points: wrong near block edges, more often far away, where
a block covers fewer pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial.transform import Rotation

from fewshot_seg.core.geometry import (
    CameraModel,
    apply_transform,
    invert_transform,
    make_transform,
    project_to_pixels,
)
from fewshot_seg.formats.images import write_label, write_rgb

VOXEL = 0.5
BLOCK = 2.0
GROUND_Z = 0.2
# RELLIS-3D ids: grass, mud (ground), bush (vegetation), water, void (unlabelled), object
# (obstacle), asphalt (ground).
BLOCK_IDS = np.array([3, 33, 19, 6, 0, 9, 10, 3, 19], dtype=np.uint32)
WATER_ID, VOID_ID = 6, 0
THING_ID = 9  # RELLIS object: instance 7 in the high 16 bits
# SemanticKITTI ids, block by block as above: terrain (grass), road (ground), vegetation,
# moving-car (obstacle; no water in SemanticKITTI), unlabeled (unlabelled), 255
# moving-motorcyclist (obstacle, not unlabelled), sidewalk (ground), terrain, trunk
# (vegetation).
SEMANTIC_KITTI_IDS = np.array([72, 40, 70, 252, 0, 255, 48, 72, 71], dtype=np.uint32)
SCANS = 4
STEP_M = 1.5
WIDTH, HEIGHT = 640, 400
FX = 500.0
RELLIS_DIST = np.array([-0.134313, -0.025905, 0.002181, 0.00084, 0.0])
T0_NS = 1_581_624_652_000_000_000
PERIOD_NS = 100_000_000

# Camera axes (OpenCV: x right, y down, z forward) in the LiDAR frame (x fwd, y left, z up),
# pitched down 8 degrees, 0.1 m ahead of and 0.2 m below the LiDAR.
_LOOK_AHEAD = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
T_LIDAR_CAMERA = make_transform(
    _LOOK_AHEAD @ Rotation.from_euler("x", -8, degrees=True).as_matrix(), [0.1, 0.0, -0.2]
)


def block_ids(xy: np.ndarray, ids: np.ndarray = BLOCK_IDS) -> np.ndarray:
    """Raw id of ground points (N, 2) (m): one class of ``ids`` per 2 m block."""
    b = np.floor(xy / BLOCK).astype(np.int64)
    return ids[(b[:, 0] * 7 + b[:, 1] * 3) % len(ids)]


def lidar_pose(k: int) -> np.ndarray:
    """T_world_lidar of scan k: 1.8 m above the ground, driving along x, yawing slowly."""
    yaw = Rotation.from_euler("z", 1.5 * k, degrees=True).as_matrix()
    return make_transform(yaw, [STEP_M * k, 0.3 * k, GROUND_Z + 1.8])


def render(k: int, ids: np.ndarray = BLOCK_IDS) -> tuple[np.ndarray, np.ndarray]:
    """Scan k.

    (N, 4) float32 points in the LiDAR frame (no-returns all zero) and (N,) uint32 labels
    (the raw id of ``ids`` in the low 16 bits, an instance id in the high 16: 7 on the
    RELLIS objects and SemanticKITTI's moving things; void / unlabeled 0 for no-returns).
    """
    az = np.linspace(-np.pi, np.pi, 1440, endpoint=False)
    el = np.radians(np.linspace(-22.0, -1.9, 28))
    a, e = np.meshgrid(az, el)
    rays = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    T = lidar_pose(k)
    dirs = rays @ T[:3, :3].T
    t = (GROUND_Z - T[2, 3]) / dirs[:, 2]
    hit = t < 55.0
    world = T[:3, 3] + t[:, None] * dirs
    points = np.zeros((len(rays), 4), dtype=np.float32)
    points[hit, :3] = apply_transform(invert_transform(T), world[hit])
    points[hit, 3] = 0.3
    raw = np.where(hit, block_ids(world[:, :2], ids), VOID_ID).astype(np.uint32)
    instance = np.where(np.isin(raw, [THING_ID, 252, 255]), 7, 0).astype(np.uint32)
    return points, raw | (instance << 16)


def camera_model(K: np.ndarray, dist: np.ndarray, T_lidar_camera: np.ndarray) -> CameraModel:
    return CameraModel("cam", WIDTH, HEIGHT, K, dist, T_lidar_camera)


def label_image(points: np.ndarray, labels: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(H, W) uint16 raw ids: each point's label at its pixel, the nearest one elsewhere.

    The scan's own pose is the world here (the camera frame has the scan's stamp).
    """
    valid = np.abs(points[:, :3]).sum(axis=1) > 0
    xyz = points[valid, :3].astype(np.float64)
    index, rows, cols = project_to_pixels(xyz, invert_transform(camera.T_vehicle_camera), camera)
    image = np.zeros((HEIGHT, WIDTH), dtype=np.uint16)
    seen = np.zeros((HEIGHT, WIDTH), dtype=bool)
    ids = (labels[valid][index] & 0xFFFF).astype(np.uint16)
    image[rows, cols] = ids
    seen[rows, cols] = True
    # Two points of different classes on one pixel would break "perfect": none by design.
    flat = rows * WIDTH + cols
    order = np.argsort(flat, kind="stable")
    same_pixel = np.diff(flat[order]) == 0
    assert not (same_pixel & (np.diff(ids[order].astype(int)) != 0)).any()
    _, (r, c) = distance_transform_edt(~seen, return_indices=True)
    return image[r, c]


def _stamp(k: int) -> int:
    return T0_NS + k * PERIOD_NS


def _kitti_rows(T: np.ndarray) -> str:
    return " ".join(f"{v:.17g}" for v in T[:3].ravel())


def write_rellis_sequence(root: Path) -> Path:
    """A RELLIS-3D release sequence folder (with calib.txt, point and image labels)."""
    seq = root / "00000"
    folders = (
        "os1_cloud_node_kitti_bin",
        "os1_cloud_node_semantickitti_label_id",
        "pylon_camera_node",
        "pylon_camera_node_label_id",
    )
    for name in folders:
        (seq / name).mkdir(parents=True)
    K = np.array([[FX, 0, WIDTH / 2], [0, FX, HEIGHT / 2], [0, 0, 1.0]])
    camera = camera_model(K, RELLIS_DIST, T_LIDAR_CAMERA)
    poses = []
    for k in range(SCANS):
        points, labels = render(k)
        points.tofile(seq / folders[0] / f"{k:06d}.bin")
        labels.tofile(seq / folders[1] / f"{k:06d}.label")
        stamp = _stamp(k)
        stem = f"frame{k:06d}-{stamp // 10**9}_{(stamp // 10**6) % 1000:03d}"
        ids = label_image(points, labels, camera).astype(np.uint8)  # RELLIS ids < 256
        write_rgb(seq / folders[2] / f"{stem}.jpg", np.repeat(ids[..., None] * 7, 3, axis=2))
        write_label(seq / folders[3] / f"{stem}.png", ids)
        poses.append(_kitti_rows(lidar_pose(k)))
    (seq / "poses.txt").write_text("\n".join(poses) + "\n")
    identity = _kitti_rows(np.eye(4))
    (seq / "calib.txt").write_text(
        "".join(f"P{i}: {identity}\n" for i in range(4)) + f"Tr: {identity}\n"
    )
    (seq / "camera_info.txt").write_text(f"{FX} {FX} {WIDTH / 2} {HEIGHT / 2}\n")
    qx, qy, qz, qw = Rotation.from_matrix(T_LIDAR_CAMERA[:3, :3]).as_quat().tolist()
    tx, ty, tz = T_LIDAR_CAMERA[:3, 3].tolist()
    (seq / "transforms.yaml").write_text(
        "os1_cloud_node-pylon_camera_node:\n"
        f"  q: {{w: {qw!r}, x: {qx!r}, y: {qy!r}, z: {qz!r}}}\n"
        f"  t: {{x: {tx!r}, y: {ty!r}, z: {tz!r}}}\n"
    )
    return seq


# KITTI: Tr = T_cam0_lidar (LiDAR 0.3 m behind and 0.1 m above camera 0); image_2 is 6 cm
# to the left of camera 0, P2 = K [I | t] with t its offset.
T_CAM0_LIDAR = invert_transform(
    make_transform(T_LIDAR_CAMERA[:3, :3], T_LIDAR_CAMERA[:3, 3] + [0.2, 0.0, 0.1])
)
CAM2_OFFSET = np.array([0.06, 0.0, 0.0])


def write_kitti_sequence(root: Path, *, semantic_kitti: bool = False) -> tuple[Path, Path | None]:
    """A SemanticKITTI-layout sequence and the YAML of what it does not state.

    With ``semantic_kitti`` the labels hold SemanticKITTI's own ids and no YAML is written
    (None): the shipped ``configs/mapping/kitti.yaml`` states all it needs. Otherwise RELLIS-3D
    LiDAR ids re-packed in this layout, and a YAML naming their ontology.
    """
    ids = SEMANTIC_KITTI_IDS if semantic_kitti else BLOCK_IDS
    seq = root / "08"
    for name in ("velodyne", "labels", "image_2"):
        (seq / name).mkdir(parents=True)
    (root / "image_labels").mkdir()
    K = np.array([[FX, 0, WIDTH / 2 - 3], [0, FX, HEIGHT / 2 + 2], [0, 0, 1.0]])
    T_cam2_cam0 = make_transform(np.eye(3), CAM2_OFFSET)
    T_lidar_cam2 = invert_transform(T_CAM0_LIDAR) @ invert_transform(T_cam2_cam0)
    camera = camera_model(K, np.zeros(5), T_lidar_cam2)
    poses, times = [], []
    first = lidar_pose(0)
    for k in range(SCANS):
        points, labels = render(k, ids)
        points.tofile(seq / "velodyne" / f"{k:06d}.bin")
        labels.tofile(seq / "labels" / f"{k:06d}.label")
        image_ids = label_image(points, labels, camera)
        grey = (image_ids % 32 * 7).astype(np.uint8)
        write_rgb(seq / "image_2" / f"{k:06d}.png", np.repeat(grey[..., None], 3, axis=2))
        np.save(root / "image_labels" / f"{k:06d}.npy", image_ids)
        # poses.txt: camera 0 in the frame of camera 0 at the first scan.
        T_lidar0_lidar = invert_transform(first) @ lidar_pose(k)
        poses.append(_kitti_rows(T_CAM0_LIDAR @ T_lidar0_lidar @ invert_transform(T_CAM0_LIDAR)))
        times.append(f"{k * PERIOD_NS * 1e-9:.6e}")
    (seq / "poses.txt").write_text("\n".join(poses) + "\n")
    (seq / "times.txt").write_text("\n".join(times) + "\n")
    P0 = np.hstack([K, np.zeros((3, 1))])
    P2 = K @ np.hstack([np.eye(3), CAM2_OFFSET[:, None]])
    rows = {"P0": P0, "P1": P0, "P2": P2, "P3": P2, "Tr": T_CAM0_LIDAR[:3]}
    (seq / "calib.txt").write_text(
        "".join(f"{key}: {' '.join(f'{v:.17g}' for v in m.ravel())}\n" for key, m in rows.items())
    )
    if semantic_kitti:
        return seq, None
    config = root / "kitti_rellis.yaml"
    config.write_text(
        "camera: {folder: image_2}\nontology: offroad6\n"
        f"start_ns: {T0_NS}\nlidar_labels: {{ontology: rellis_lidar, remap: rellis_lidar}}\n"
    )
    return seq, config


def kitti_label_semantics(log: Path, root: Path, remap_name: str = "rellis_lidar") -> None:
    """Write the label images of a converted KITTI log as one-hot ``semantics/``.

    KITTI has no image labels, so the test adds what ``--labels-as-semantics`` does for
    RELLIS: each frame's label image (raw ids), remapped by ``remap_name``, at the stamp of
    the log's scan of that frame.
    """
    from fewshot_seg.core.ontology import load_remap
    from fewshot_seg.formats.logs import LogFolder
    from fewshot_seg.formats.logs.rellis import label_semantics

    remap = load_remap(remap_name)
    out = log / "semantics" / "image_2"
    out.mkdir(parents=True)
    stamps = [scan.stamp for scan in LogFolder(log).iter_scans()]
    for k, stamp in enumerate(stamps):
        path = root / "image_labels" / f"{k:06d}.npy"
        np.save(out / f"{stamp}.npy", label_semantics(np.load(path), remap, path))
