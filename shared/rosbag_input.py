"""rosbag2 input: one RGB-D frame of a recorded bag (sqlite3 or MCAP) as a :class:`shared.scene.Scene`.

``rosbags`` reads both storage formats without ROS (the ``ros2`` extra). The colour image nearest
the requested time is taken, with the depth image and camera info nearest to it; the camera's pose
in the base frame (``panda_link0`` by default) comes from ``/tf_static`` and the latest ``/tf``
samples up to that time. Depth images are understood as ``16UC1`` millimetres (what
realsense2_camera records) or ``32FC1`` metres. The defaults are realsense2_camera's topic names
with the colour-aligned depth (``align_depth.enable:=true``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shared.geometry import BASE_FRAME
from shared.ros_msgs import (
    RosMessageError,
    TfTree,
    colour_image,
    depth_image_m,
    intrinsics,
    stamp_ns_of,
    typestore,
)
from shared.scene import Scene, SceneError

log = logging.getLogger(__name__)

RGB_TOPIC = "/camera/camera/color/image_raw"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/camera/color/camera_info"
TF_TOPICS = ("/tf_static", "/tf")


class BagError(SceneError):
    """A bag this project cannot plan on; the message says what is missing and what the bag has."""


@dataclass(frozen=True)
class BagTopics:
    """Which topics of the bag hold the camera (realsense2_camera's defaults)."""

    rgb: str = RGB_TOPIC
    depth: str = DEPTH_TOPIC
    info: str = INFO_TOPIC


def _open(path: Path) -> Any:
    """An ``AnyReader`` on a bag directory, or on the directory of a single ``.db3``/``.mcap`` file."""
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise BagError(f"{path}: no such bag (give a rosbag2 directory or its .db3 / .mcap file)")
    bag_dir = path if path.is_dir() else path.parent
    if not (bag_dir / "metadata.yaml").exists():
        raise BagError(f"{bag_dir}: no metadata.yaml; not a rosbag2 directory")
    try:
        return AnyReader([bag_dir], default_typestore=typestore())
    except Exception as exc:  # rosbags raises its own ReaderError / AnyReaderError
        raise BagError(f"{bag_dir}: not a readable rosbag2 ({type(exc).__name__}: {exc})") from None


def _nearest(stamps: list[int], t_ns: int) -> int:
    return int(np.argmin(np.abs(np.asarray(stamps, dtype=np.int64) - t_ns)))


def read_bag_scene(path: str | Path, topics: BagTopics | None = None, *, at_s: float = 0.0,
                   base_frame: str = BASE_FRAME) -> Scene:
    """The frame ``at_s`` seconds after the bag's start (the nearest colour image) as a validated
    scene; raises :class:`BagError` naming the missing topic, encoding or transform."""
    topics = topics or BagTopics()
    with _open(Path(path)) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        missing = [t for t in (topics.rgb, topics.depth, topics.info) if t not in by_topic]
        if missing:
            raise BagError(f"{path}: no topic {', '.join(missing)}; the bag has {', '.join(sorted(by_topic))} "
                           "(choose with --rgb-topic / --depth-topic / --info-topic)")
        t_want = reader.start_time + int(at_s * 1e9)
        want = [by_topic[t] for t in (topics.rgb, topics.depth, topics.info)]
        tf_conns = [by_topic[t] for t in TF_TOPICS if t in by_topic]
        stamps: dict[str, list[int]] = {t: [] for t in (topics.rgb, topics.depth, topics.info)}
        raws: dict[str, list[bytes]] = {t: [] for t in stamps}
        tf_msgs: list[tuple[int, bool, bytes]] = []
        for conn, t_ns, raw in reader.messages(connections=want + tf_conns):
            if conn.topic in stamps:
                stamps[conn.topic].append(t_ns)
                raws[conn.topic].append(raw)
            else:
                tf_msgs.append((t_ns, conn.topic == "/tf_static", raw))
        k = _nearest(stamps[topics.rgb], t_want)
        t_rgb = stamps[topics.rgb][k]
        try:
            rgb_msg = reader.deserialize(raws[topics.rgb][k], by_topic[topics.rgb].msgtype)
            depth_msg = reader.deserialize(raws[topics.depth][_nearest(stamps[topics.depth], t_rgb)],
                                           by_topic[topics.depth].msgtype)
            info_msg = reader.deserialize(raws[topics.info][_nearest(stamps[topics.info], t_rgb)],
                                          by_topic[topics.info].msgtype)
            tree = TfTree()
            for t_ns, static, raw in tf_msgs:
                if static or t_ns <= t_rgb:
                    tree.add(reader.deserialize(raw, "tf2_msgs/msg/TFMessage"))
            rgb, depth, K = colour_image(rgb_msg), depth_image_m(depth_msg), intrinsics(info_msg)
        except RosMessageError as exc:
            raise BagError(f"{path}: {exc}") from None
        camera_frame = rgb_msg.header.frame_id.lstrip("/")
        if tf_conns:
            try:
                T_world_camera = tree.lookup(base_frame, camera_frame)
            except RosMessageError as exc:
                raise BagError(f"{path}: {exc} (set the base frame with --base-frame)") from None
        else:
            log.warning("%s has no /tf_static or /tf: the camera pose is the identity in %s", path, base_frame)
            T_world_camera = np.eye(4)
        if depth.shape != rgb.shape[:2]:
            raise BagError(f"{path}: depth {depth.shape} and colour {rgb.shape[:2]} differ in size; record the "
                           "colour-aligned depth (realsense2_camera align_depth.enable:=true)")
        meta = {"source": "rosbag2", "bag": str(path), "stamp_ns": stamp_ns_of(rgb_msg.header),
                "t_from_start_s": round((t_rgb - reader.start_time) / 1e9, 6), "camera_frame": camera_frame,
                "base_frame": base_frame, "topics": [topics.rgb, topics.depth, topics.info]}
    try:
        return Scene(rgb=rgb, depth=depth, K=K, T_world_camera=T_world_camera, meta=meta)
    except SceneError as exc:
        raise BagError(f"{path}: {exc}") from None
