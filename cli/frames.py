"""Where a command's RGB-D frame comes from: a scene file (``--scene``) or a rosbag2 (``--bag``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.geometry import BASE_FRAME, CAMERA_OPTICAL_FRAME
from shared.rosbag_input import DEPTH_TOPIC, INFO_TOPIC, RGB_TOPIC


def add_input_arguments(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """``--scene F.npz`` | ``--bag DIR|FILE`` with the bag's topic, time and base-frame flags."""
    source = p.add_mutually_exclusive_group(required=required)
    source.add_argument("--scene", help="scene file (.npz, see README) or a bundled scene name")
    source.add_argument("--bag", help="rosbag2 directory or its .db3 / .mcap file (sqlite3 or MCAP)")
    bag = p.add_argument_group("rosbag2 input (with --bag)")
    bag.add_argument("--rgb-topic", default=RGB_TOPIC, help=f"colour image topic (default {RGB_TOPIC})")
    bag.add_argument("--depth-topic", default=DEPTH_TOPIC,
                     help=f"colour-aligned depth topic, 16UC1 mm or 32FC1 m (default {DEPTH_TOPIC})")
    bag.add_argument("--info-topic", default=INFO_TOPIC, help=f"colour camera_info topic (default {INFO_TOPIC})")
    bag.add_argument("--at", type=float, default=0.0, metavar="SECONDS",
                     help="plan on the colour frame nearest this many seconds after the bag's start (default 0)")
    bag.add_argument("--base-frame", default=BASE_FRAME,
                     help=f"tf frame the camera pose is expressed in (default {BASE_FRAME})")


def scene_from_args(args: argparse.Namespace):
    """The :class:`Scene` the flags name; a bad file raises :class:`shared.scene.SceneError` (the
    command turns it into one line, rc 2). A scene file too large for a ``segment`` request is refused
    from its header, before it is loaded."""
    from shared.channels import rpc
    from shared.scene import SceneError, load_scene

    if getattr(args, "bag", None):
        from shared.rosbag_input import BagTopics, read_bag_scene

        return read_bag_scene(args.bag, BagTopics(args.rgb_topic, args.depth_topic, args.info_topic),
                              at_s=args.at, base_frame=args.base_frame)
    path = Path(args.scene)
    if not path.suffix and not path.exists():
        from database.scenes import bundled_scene

        try:
            path = bundled_scene(args.scene)[0]
        except KeyError as exc:
            raise SceneError(exc.args[0]) from None
    return load_scene(path, max_frame_bytes=rpc("perception", "segment").max_request_bytes)


def frame_from_args(args: argparse.Namespace):
    """The wire :class:`Frame` the flags name (see :func:`scene_from_args`)."""
    from shared.scene import scene_to_frame

    scene = scene_from_args(args)
    return scene_to_frame(scene, stamp_ns=int(scene.meta.get("stamp_ns", 0)),
                          camera=str(scene.meta.get("camera_frame", CAMERA_OPTICAL_FRAME)))

