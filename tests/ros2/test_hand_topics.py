"""The ROS 2 hand topics become the bridge's hand stream messages in the base frame: a
PointStamped and a PoseStamped (z axis = the palm's normal), after a CDR round trip, through a
camera transform."""

from __future__ import annotations

import numpy as np

from services.ros2_bridge.convert import HAND_TOPICS, hand_point
from shared import ros_msgs
from shared.geometry import axis_angle


def camera_in_base() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    T[:3, 3] = [0.1, 0.0, 0.5]
    return T


def round_trip(message: object, msgtype: str) -> object:
    return ros_msgs.deserialize(ros_msgs.serialize(message), msgtype)


def test_a_point_stamped_hand_in_the_camera_frame() -> None:
    msgtype = HAND_TOPICS["hand"]
    message = ros_msgs.msg(msgtype, header=ros_msgs.header("camera_color_optical_frame", 1_500_000_000),
                           point=ros_msgs.msg("geometry_msgs/msg/Point", x=0.2, y=0.0, z=0.3))
    hand = hand_point(round_trip(message, msgtype), msgtype, camera_in_base())
    assert hand.frame_id == "panda_link0" and hand.palm_normal is None and hand.stamp_ns == 1_500_000_000
    assert np.allclose(hand.position_m, [0.1, 0.2, 0.8])  # x of the camera is y of the base


def test_a_pose_stamped_hand_carries_the_palm_normal() -> None:
    msgtype = HAND_TOPICS["hand_pose"]
    palm = np.eye(4)
    palm[:3, :3] = axis_angle(np.array([0.0, 1.0, 0.0]), -np.pi / 2)  # z axis along -x
    palm[:3, 3] = [0.6, 0.1, 0.4]
    message = ros_msgs.pose_stamped(palm, "panda_link0", 7)
    hand = hand_point(round_trip(message, msgtype), msgtype, np.eye(4))
    assert np.allclose(hand.position_m, [0.6, 0.1, 0.4])
    assert hand.palm_normal is not None and np.allclose(hand.palm_normal, [-1.0, 0.0, 0.0])
