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


class _Nearest:
    """The sample of one topic nearest a time, kept while streaming through the bag (one raw message
    in memory, not the topic)."""

    def __init__(self, t_ns: int) -> None:
        self.t_want = t_ns
        self.t_ns: int | None = None
        self.raw: bytes | None = None

    def offer(self, t_ns: int, raw: bytes) -> None:
        if self.t_ns is None or abs(t_ns - self.t_want) < abs(self.t_ns - self.t_want):
            self.t_ns, self.raw = t_ns, raw

    def settled(self, t_ns: int) -> bool:
        """Past the wanted time with a candidate: later samples can only be farther."""
        return self.t_ns is not None and t_ns > self.t_want and t_ns - self.t_want >= abs(self.t_ns - self.t_want)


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
        # pass 1: the colour image nearest the time; pass 2: depth and info nearest that image, and
        # every transform sent up to it; both passes stop as soon as later samples can only be farther
        colour = _Nearest(reader.start_time + int(at_s * 1e9))
        for _, t_ns, raw in reader.messages(connections=[by_topic[topics.rgb]]):
            if colour.settled(t_ns):
                break
            colour.offer(t_ns, raw)
        if colour.t_ns is None:
            raise BagError(f"{path}: no message on {topics.rgb}")
        t_rgb = colour.t_ns
        near = {topics.depth: _Nearest(t_rgb), topics.info: _Nearest(t_rgb)}
        tf_conns = [by_topic[t] for t in TF_TOPICS if t in by_topic]
        tree = TfTree()
        try:
            for conn, t_ns, raw in reader.messages(connections=[by_topic[topics.depth], by_topic[topics.info],
                                                                *tf_conns]):
                if all(n.settled(t_ns) for n in near.values()):
                    break
                if conn.topic in near:
                    near[conn.topic].offer(t_ns, raw)
                elif t_ns <= t_rgb:
                    tree.add(reader.deserialize(raw, "tf2_msgs/msg/TFMessage"))
            empty = [t for t, n in near.items() if n.raw is None]
            if empty:
                raise BagError(f"{path}: no message on {', '.join(empty)}")
            rgb_msg = reader.deserialize(colour.raw, by_topic[topics.rgb].msgtype)
            depth_msg = reader.deserialize(near[topics.depth].raw, by_topic[topics.depth].msgtype)
            info_msg = reader.deserialize(near[topics.info].raw, by_topic[topics.info].msgtype)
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
