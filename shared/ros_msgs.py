"""ROS 2 messages without ROS: CDR, type hashes and conversions to and from numpy, via ``rosbags``.

``rosbags`` (pure Python, the ``ros2`` extra) carries the message definitions of each ROS 2
distribution, serialises them to CDR (what rmw_zenoh and rosbag2 carry) and computes their REP 2011
type hashes (``RIHS01_<sha256>``). Humble predates type hashes; see
:data:`services.ros2_bridge.rmw.HUMBLE_TYPE_HASH` for how the ROS 2 role meets Humble peers.

Shared by the rosbag2 input (``shared.rosbag_input``) and the ROS 2 role (``services.ros2_bridge``);
``rosbags`` is imported on first use, so importing this module costs nothing on the robot.
Conventions: images follow ``sensor_msgs/Image`` encodings (``rgb8``, ``bgr8``, ``rgba8``,
``bgra8``, ``mono8`` for colour; ``16UC1``/``mono16`` depth in millimetres, ``32FC1`` depth in
metres, 0 or NaN = no return); stamps are integer nanoseconds.
"""

from __future__ import annotations

import functools
from collections import deque
from typing import Any

import numpy as np

from shared.errors import DefaultCodedError, ErrorCode
from shared.geometry import matrix_from_pose, pose_from_matrix

#: The message definitions the hashes and CDR layouts come from.
DEFAULT_DISTRO = "jazzy"


class RosMessageError(DefaultCodedError, ValueError):
    """A ROS message this project cannot use (encoding, size, missing transform); says which and why."""

    default_code = ErrorCode.INVALID_ARGUMENT


@functools.cache
def typestore(distro: str = DEFAULT_DISTRO) -> Any:
    """The ``rosbags`` typestore of a ROS 2 distribution (``humble``, ``jazzy`` ...)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise RosMessageError("ROS 2 support needs the ros2 extra: pip install 'aft-handover[ros2]'") from exc
    try:
        return get_typestore(Stores[f"ROS2_{distro.upper()}"])
    except KeyError:
        raise RosMessageError(f"unknown ROS 2 distribution {distro!r}") from None


def msg(msgtype: str, **fields: Any) -> Any:
    """A message object of ``msgtype`` (``"geometry_msgs/msg/PoseStamped"``) from the Jazzy store."""
    return typestore().types[msgtype](**fields)


def serialize(message: Any) -> bytes:
    """CDR bytes (little-endian, with the 4-byte encapsulation header) of a message object."""
    return bytes(typestore().serialize_cdr(message, message.__msgtype__))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """The message object of CDR ``data``; :class:`RosMessageError` when it does not decode."""
    try:
        return typestore().deserialize_cdr(bytes(data), msgtype)
    except Exception as exc:  # rosbags raises struct / index / assertion errors on bad bytes
        raise RosMessageError(f"not a CDR {msgtype}: {type(exc).__name__}: {exc}") from None


def type_hash(msgtype: str) -> str:
    """REP 2011 type hash ``RIHS01_<64 hex>`` of ``msgtype`` in the Jazzy definitions."""
    return typestore().hash_rihs01(msgtype)


# ---- builders ---------------------------------------------------------------------------------


def stamp(stamp_ns: int) -> Any:
    return msg("builtin_interfaces/msg/Time", sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def stamp_ns_of(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def header(frame_id: str, stamp_ns: int = 0) -> Any:
    return msg("std_msgs/msg/Header", stamp=stamp(stamp_ns), frame_id=frame_id)


def pose(T: np.ndarray) -> Any:
    """``geometry_msgs/Pose`` of a rigid transform (4, 4)."""
    p, q = pose_from_matrix(T)
    return msg("geometry_msgs/msg/Pose", position=msg("geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2]),
               orientation=msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))


def pose_stamped(T: np.ndarray, frame_id: str, stamp_ns: int = 0) -> Any:
    return msg("geometry_msgs/msg/PoseStamped", header=header(frame_id, stamp_ns), pose=pose(T))


def matrix_of_pose(p: Any) -> np.ndarray:
    """(4, 4) of a ``geometry_msgs/Pose``."""
    o = p.orientation
    return matrix_from_pose([p.position.x, p.position.y, p.position.z], [o.x, o.y, o.z, o.w])


def matrix_of_transform(t: Any) -> np.ndarray:
    """(4, 4) of a ``geometry_msgs/Transform``."""
    r = t.rotation
    return matrix_from_pose([t.translation.x, t.translation.y, t.translation.z], [r.x, r.y, r.z, r.w])


def string(text: str) -> Any:
    return msg("std_msgs/msg/String", data=text)


#: ``sensor_msgs/PointField`` datatype FLOAT32.
_FLOAT32 = 7


def point_cloud2(points: np.ndarray, frame_id: str, stamp_ns: int = 0, **fields: np.ndarray) -> Any:
    """An unordered ``sensor_msgs/PointCloud2`` of ``points`` (N, 3) with x, y, z and one float32
    field per keyword (each (N,)), little-endian, dense."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    columns = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    for name, values in fields.items():
        values = np.asarray(values, dtype=np.float32).reshape(-1)
        if len(values) != len(pts):
            raise RosMessageError(f"field {name} has {len(values)} values for {len(pts)} points")
        columns[name] = values
    table = np.stack(list(columns.values()), axis=1).astype("<f4")
    point_fields = [msg("sensor_msgs/msg/PointField", name=name, offset=4 * k, datatype=_FLOAT32, count=1)
                    for k, name in enumerate(columns)]
    return msg("sensor_msgs/msg/PointCloud2", header=header(frame_id, stamp_ns), height=1, width=len(pts),
               fields=point_fields, is_bigendian=False, point_step=4 * len(columns),
               row_step=4 * len(columns) * len(pts), data=np.frombuffer(table.tobytes(), np.uint8), is_dense=True)


def point_cloud2_fields(cloud: Any) -> dict[str, np.ndarray]:
    """``{field name: (N,) float32}`` of a PointCloud2 whose fields are all float32."""
    names = [f.name for f in cloud.fields]
    if any(f.datatype != _FLOAT32 or f.count != 1 for f in cloud.fields) or cloud.point_step != 4 * len(names):
        raise RosMessageError("only packed float32 point fields are read")
    n = int(cloud.width) * int(cloud.height)
    table = np.frombuffer(bytes(cloud.data), dtype=">f4" if cloud.is_bigendian else "<f4").reshape(n, len(names))
    return {name: table[:, k].astype(np.float32) for k, name in enumerate(names)}


# ---- images -----------------------------------------------------------------------------------

_COLOUR = {"rgb8": (3, [0, 1, 2]), "bgr8": (3, [2, 1, 0]), "rgba8": (4, [0, 1, 2]), "bgra8": (4, [2, 1, 0]),
           "mono8": (1, [0, 0, 0])}


def _pixels(image: Any, dtype: str, channels: int) -> np.ndarray:
    """(H, W, C) view of an Image's data honouring ``step`` (row padding) and byte order."""
    h, w, step = int(image.height), int(image.width), int(image.step)
    itemsize = np.dtype(dtype).itemsize
    data = np.asarray(image.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * channels * itemsize or data.size < h * step:
        raise RosMessageError(f"image {w}x{h} step {step} does not fit its {data.size} data bytes")
    rows = data[: h * step].reshape(h, step)[:, : w * channels * itemsize]
    order = ">" if image.is_bigendian else "<"
    return np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).reshape(h, w, channels)


def colour_image(image: Any) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour ``sensor_msgs/Image``."""
    enc = image.encoding.lower()
    if enc not in _COLOUR:
        raise RosMessageError(f"colour image encoding {image.encoding!r} not read; use one of {', '.join(_COLOUR)}")
    channels, order = _COLOUR[enc]
    return np.ascontiguousarray(_pixels(image, "u1", channels)[:, :, order])


def depth_image_m(image: Any) -> np.ndarray:
    """(H, W) float32 metres of a depth ``sensor_msgs/Image``: ``16UC1``/``mono16`` in millimetres
    (as realsense2_camera publishes it), ``32FC1`` in metres; 0 stays 0 (no return)."""
    enc = image.encoding.upper()
    if enc in ("16UC1", "MONO16"):
        return (_pixels(image, "u2", 1)[:, :, 0].astype(np.float32) / np.float32(1000.0)).astype(np.float32)
    if enc == "32FC1":
        return _pixels(image, "f4", 1)[:, :, 0].astype(np.float32)
    raise RosMessageError(f"depth image encoding {image.encoding!r} not read; use 16UC1 (mm) or 32FC1 (m)")


def intrinsics(info: Any) -> np.ndarray:
    """(3, 3) float64 ``K`` of a ``sensor_msgs/CameraInfo`` (row-major ``k``)."""
    K = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RosMessageError(f"camera_info has no usable intrinsics: k = {K.reshape(-1).tolist()}")
    return K


def image(array: np.ndarray, encoding: str, frame_id: str, stamp_ns: int = 0) -> Any:
    """A ``sensor_msgs/Image`` of an (H, W) or (H, W, C) array, packed rows, little-endian."""
    a = np.ascontiguousarray(array)
    h, w = a.shape[:2]
    return msg("sensor_msgs/msg/Image", header=header(frame_id, stamp_ns), height=h, width=w, encoding=encoding,
               is_bigendian=0, step=a.nbytes // h, data=np.frombuffer(a.astype(a.dtype.newbyteorder("<")).tobytes(),
                                                                       np.uint8))


def camera_info(K: np.ndarray, width: int, height: int, frame_id: str, stamp_ns: int = 0) -> Any:
    """A ``sensor_msgs/CameraInfo`` of a pinhole camera without distortion."""
    K = np.asarray(K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    return msg("sensor_msgs/msg/CameraInfo", header=header(frame_id, stamp_ns), height=height, width=width,
               distortion_model="plumb_bob", d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1),
               p=P.reshape(-1), binning_x=0, binning_y=0,
               roi=msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0,
                       do_rectify=False))


def transform_stamped(T: np.ndarray, parent: str, child: str, stamp_ns: int = 0) -> Any:
    """A ``geometry_msgs/TransformStamped``: where ``child`` is in ``parent``."""
    p, q = pose_from_matrix(T)
    return msg("geometry_msgs/msg/TransformStamped", header=header(parent, stamp_ns), child_frame_id=child,
               transform=msg("geometry_msgs/msg/Transform",
                             translation=msg("geometry_msgs/msg/Vector3", x=p[0], y=p[1], z=p[2]),
                             rotation=msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3])))


# ---- transforms -------------------------------------------------------------------------------


class TfTree:
    """The frames of ``tf2_msgs/TFMessage`` samples (``/tf_static`` and ``/tf``): the latest
    transform of each parent -> child edge, looked up along the tree in either direction."""

    def __init__(self) -> None:
        self._edges: dict[tuple[str, str], np.ndarray] = {}

    def add(self, tf_message: Any) -> None:
        for t in tf_message.transforms:
            parent, child = t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/")
            self._edges[(parent, child)] = matrix_of_transform(t.transform)

    @property
    def frames(self) -> set[str]:
        return {f for edge in self._edges for f in edge}

    def lookup(self, target: str, source: str) -> np.ndarray:
        """(4, 4) ``T_target_source``: points in ``source`` mapped into ``target``; raises
        :class:`RosMessageError` naming the frames when they are not connected."""
        target, source = target.lstrip("/"), source.lstrip("/")
        links: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (parent, child), T in self._edges.items():
            links.setdefault(parent, []).append((child, T))
            links.setdefault(child, []).append((parent, np.linalg.inv(T)))
        found = {target: np.eye(4)}
        todo = deque([target])
        while todo:
            frame = todo.popleft()
            for nxt, T in links.get(frame, []):
                if nxt not in found:
                    found[nxt] = found[frame] @ T
                    todo.append(nxt)
        if source not in found:
            known = ", ".join(sorted(self.frames)) or "none"
            raise RosMessageError(f"no transform from {source} to {target} in the tf tree (frames: {known})")
        return found[source]
