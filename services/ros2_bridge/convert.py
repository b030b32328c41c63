"""Plans to ROS 2 messages and camera messages to a wire :class:`Frame` (pure; no session)."""

from __future__ import annotations

from typing import Any

import numpy as np

from shared import ros_msgs
from shared.geometry import BASE_FRAME
from shared.pipeline import PlanResult
from shared.wire.bridge import HandPoint
from shared.wire.common import Frame, JointTrajectory

#: Drawing sizes of the gripper symbol in RViz (a schematic, not the hand's collision geometry).
SYMBOL_FINGER_M = 0.05
SYMBOL_STEM_M = 0.06
SYMBOL_LINE_M = 0.004
#: Marker actions of visualization_msgs/Marker.
_LINE_LIST, _ADD, _DELETEALL = 5, 0, 3


def grasp_pose(result: PlanResult, stamp_ns: int = 0) -> Any:
    """The chosen grasp (``panda_hand_tcp`` in ``panda_link0``) as a PoseStamped."""
    return ros_msgs.pose_stamped(result.T_world_grasp, BASE_FRAME, stamp_ns)


def handover_pose(result: PlanResult, stamp_ns: int = 0) -> Any:
    return ros_msgs.pose_stamped(np.asarray(result.handover.T_world_grasp_at_handover), BASE_FRAME, stamp_ns)


def object_cloud(result: PlanResult, stamp_ns: int = 0) -> Any:
    """The object's points in ``panda_link0`` with the field ``human_grasp`` (heat in [0, 1], what
    the planner avoided) and ``human_area`` (1 inside the area, else 0)."""
    return ros_msgs.point_cloud2(np.asarray(result.segment.points_world), BASE_FRAME, stamp_ns,
                                 human_grasp=np.asarray(result.human_heat),
                                 human_area=np.asarray(result.human_area, dtype=np.float32))


def _gripper_segments(T: np.ndarray, width_m: float) -> np.ndarray:
    """(2k, 3) world points, pairs of a LINE_LIST: two fingers, the bar between them, the stem."""
    h, f, s = width_m / 2, SYMBOL_FINGER_M, SYMBOL_STEM_M
    local = np.array([[0, -h, 0], [0, -h, -f], [0, h, 0], [0, h, -f], [0, -h, -f], [0, h, -f],
                      [0, 0, -f], [0, 0, -f - s]], dtype=np.float64)
    return local @ T[:3, :3].T + T[:3, 3]


def _marker(stamp_ns: int, marker_id: int, action: int, points: np.ndarray,
            rgba: tuple[float, float, float, float], text: str = "") -> Any:
    """A ``visualization_msgs/Marker`` LINE_LIST in ``panda_link0`` (Jazzy fields, all set)."""
    m = ros_msgs.msg
    empty = np.zeros(0, np.uint8)
    return m("visualization_msgs/msg/Marker", header=ros_msgs.header(BASE_FRAME, stamp_ns), ns="grasps",
             id=marker_id, type=_LINE_LIST, action=action, pose=ros_msgs.pose(np.eye(4)),
             scale=m("geometry_msgs/msg/Vector3", x=SYMBOL_LINE_M, y=0.0, z=0.0),
             color=m("std_msgs/msg/ColorRGBA", r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
             lifetime=m("builtin_interfaces/msg/Duration", sec=0, nanosec=0), frame_locked=False,
             points=[m("geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2]) for p in points], colors=[],
             texture_resource="", texture=m("sensor_msgs/msg/CompressedImage", header=ros_msgs.header(""),
                                            format="", data=empty),
             uv_coordinates=[], text=text, mesh_resource="",
             mesh_file=m("visualization_msgs/msg/MeshFile", filename="", data=empty),
             mesh_use_embedded_materials=False)


def grasp_markers(result: PlanResult, stamp_ns: int = 0, top: int = 5) -> Any:
    """A MarkerArray: a DELETEALL, then the gripper at the chosen grasp (green, opaque) and at the
    next ``top - 1`` candidates (grey, faded), namespace ``grasps``, id = rank + 1."""
    g = result.grasp
    markers = [_marker(stamp_ns, 0, _DELETEALL, np.zeros((0, 3)), (0.0, 0.0, 0.0, 0.0))]
    for rank in range(min(top, len(g.width_m))):
        pts = _gripper_segments(np.asarray(g.T_world_grasp[rank]), float(g.width_m[rank]))
        rgba = (0.1, 0.8, 0.2, 1.0) if rank == 0 else (0.6, 0.6, 0.6, 0.4)
        markers.append(_marker(stamp_ns, rank + 1, _ADD, pts, rgba, f"grasp {rank}"))
    return ros_msgs.msg("visualization_msgs/msg/MarkerArray", markers=markers)


def joint_trajectory(trajectory: JointTrajectory, stamp_ns: int = 0) -> Any:
    """A ``trajectory_msgs/JointTrajectory`` of the planner's trajectory (rad, rad/s, rad/s^2)."""
    t = np.asarray(trajectory.t_s)
    q, qd, qdd = (np.asarray(a) for a in (trajectory.q, trajectory.qd, trajectory.qdd))
    def duration(t_s: float) -> Any:
        sec, nanosec = divmod(round(t_s * 1e9), 1_000_000_000)
        return ros_msgs.msg("builtin_interfaces/msg/Duration", sec=sec, nanosec=nanosec)

    points = [ros_msgs.msg("trajectory_msgs/msg/JointTrajectoryPoint", positions=q[k], velocities=qd[k],
                           accelerations=qdd[k], effort=np.zeros(0), time_from_start=duration(float(t[k])))
              for k in range(len(t))]
    return ros_msgs.msg("trajectory_msgs/msg/JointTrajectory", header=ros_msgs.header(BASE_FRAME, stamp_ns),
                        joint_names=list(trajectory.joint_names), points=points)


def frame_of(rgb_msg: Any, depth_msg: Any, info_msg: Any, T_world_camera: np.ndarray) -> Frame:
    """A wire frame from colour, aligned depth and camera info; raises ``RosMessageError``."""
    rgb, depth = ros_msgs.colour_image(rgb_msg), ros_msgs.depth_image_m(depth_msg)
    if depth.shape != rgb.shape[:2]:
        raise ros_msgs.RosMessageError(f"depth {depth.shape} and colour {rgb.shape[:2]} differ in size: subscribe "
                                       "to the colour-aligned depth (align_depth.enable:=true)")
    return Frame(rgb=rgb, depth=depth, K=ros_msgs.intrinsics(info_msg), T_world_camera=T_world_camera,
                 stamp_ns=ros_msgs.stamp_ns_of(rgb_msg.header), camera=rgb_msg.header.frame_id)


#: The hand topics (under the prefix) and their types: the palm centre alone, or the palm as a pose
#: whose z axis is the palm's outward normal.
HAND_TOPICS = {"hand": "geometry_msgs/msg/PointStamped", "hand_pose": "geometry_msgs/msg/PoseStamped"}


def hand_point(message: Any, msgtype: str, T_base_frame: np.ndarray, source: str = "ros2") -> HandPoint:
    """The person's hand from a ``PointStamped`` (the palm centre) or a ``PoseStamped`` (the palm
    centre; its z axis the palm's outward normal) in the frame of its header, carried into the base
    frame by ``T_base_frame`` (4, 4): the bridge's hand stream message."""
    T = np.asarray(T_base_frame, dtype=np.float64)
    if msgtype == HAND_TOPICS["hand"]:
        p, normal = np.array([message.point.x, message.point.y, message.point.z]), None
    else:
        palm = ros_msgs.matrix_of_pose(message.pose)
        p, normal = palm[:3, 3], T[:3, :3] @ palm[:3, 2]
    return HandPoint(frame_id=BASE_FRAME, position_m=T[:3, :3] @ p + T[:3, 3], palm_normal=normal,
                     stamp_ns=ros_msgs.stamp_ns_of(message.header), source=source)
