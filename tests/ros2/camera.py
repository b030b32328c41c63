"""A RealSense as ROS 2 records it, made from a bundled scene with rosbags' own message classes:
colour ``rgb8`` (or ``bgr8``), aligned depth ``16UC1`` mm (or ``32FC1`` m), camera info, and the
camera's pose as two edges: ``panda_link0 -> camera_link`` on ``/tf`` (the camera may move between
frames), ``camera_link -> camera_color_optical_frame`` on ``/tf_static``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
RGB, DEPTH, INFO = ("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
                    "/camera/camera/color/camera_info")
OPTICAL = "camera_color_optical_frame"
#: camera_link (x forward, z up) -> optical frame (z forward, x right, y down), as realsense2_camera has it.
R_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _header(stamp_ns: int, frame: str):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                          nanosec=stamp_ns % 10**9), frame_id=frame)


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return x, y, z, w


def _tf(parent: str, child: str, M: np.ndarray, stamp_ns: int):
    x, y, z, w = _quat(M[:3, :3])
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp_ns, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)))


def camera_messages(scene, stamp_ns: int, *, depth_encoding: str = "16UC1", colour_encoding: str = "rgb8"):
    """``{topic: (msgtype, message)}`` of one frame of ``scene`` with its transforms."""
    h, w = scene.depth.shape
    rgb = scene.rgb if colour_encoding == "rgb8" else scene.rgb[:, :, ::-1]
    depth_m = np.nan_to_num(scene.depth, nan=0.0)
    depth = np.round(depth_m * 1000).astype("<u2") if depth_encoding == "16UC1" else depth_m.astype("<f4")
    image = T["sensor_msgs/msg/Image"]
    K = np.asarray(scene.K, float)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp_ns, OPTICAL), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
        k=K.reshape(-1), r=np.eye(3).reshape(-1), p=np.hstack([K, np.zeros((3, 1))]).reshape(-1), binning_x=0,
        binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                               do_rectify=False))
    # the scene's camera pose split at camera_link, so the reader must chain two edges
    T_link_optical = np.eye(4)
    T_link_optical[:3, :3] = R_LINK_OPTICAL
    T_base_link = np.asarray(scene.T_world_camera) @ np.linalg.inv(T_link_optical)
    tf = T["tf2_msgs/msg/TFMessage"]
    static = tf(transforms=[_tf("camera_link", OPTICAL, T_link_optical, stamp_ns)])
    moving = tf(transforms=[_tf("panda_link0", "camera_link", T_base_link, stamp_ns)])
    return {
        RGB: ("sensor_msgs/msg/Image", image(header=_header(stamp_ns, OPTICAL), height=h, width=w,
                                             encoding=colour_encoding, is_bigendian=0, step=3 * w,
                                             data=np.ascontiguousarray(rgb).reshape(-1))),
        DEPTH: ("sensor_msgs/msg/Image", image(header=_header(stamp_ns, OPTICAL), height=h, width=w,
                                               encoding=depth_encoding, is_bigendian=0, step=depth.itemsize * w,
                                               data=np.frombuffer(depth.tobytes(), np.uint8))),
        INFO: ("sensor_msgs/msg/CameraInfo", info),
        "/tf_static": ("tf2_msgs/msg/TFMessage", static),
        "/tf": ("tf2_msgs/msg/TFMessage", moving),
    }


def write_bag(path: Path, frames: list[tuple[float, object]], *, storage: str, depth_encoding: str = "16UC1") -> Path:
    """A rosbag2 at ``path`` (sqlite3 or mcap) with one camera frame per ``(t_s, scene)``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    t0 = 1_700_000_000 * 10**9
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        conns: dict[str, object] = {}
        for t_s, scene in frames:
            stamp_ns = t0 + int(t_s * 1e9)
            for topic, (msgtype, message) in camera_messages(scene, stamp_ns, depth_encoding=depth_encoding).items():
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
                writer.write(conns[topic], stamp_ns, TS.serialize_cdr(message, msgtype))
    return path
