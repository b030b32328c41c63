"""The robot, defined once: the Franka Panda's joints and ready pose, the Franka hand, and the offsets
of the motions around a grasp. numpy only (the bridge imports it on the robot).

Frames are REP 105 / franka_description's (:data:`shared.geometry.BASE_FRAME`, the tool frame
:data:`shared.geometry.TOOL_FRAME` between the finger pads). The joint limits are not here: the
planner reads its own from the URDF (pinocchio), and the bridge's safety gate keeps an independent
copy on purpose (:mod:`services.robot_bridge.safety`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The arm's joints, base to flange (franka_description, ``sensor_msgs/JointState`` order).
PANDA_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The hand's finger joints (the planner's kinematic model locks them).
PANDA_FINGER_JOINT_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
#: Franka's "ready" configuration, rad (7,), read-only.
PANDA_READY_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
PANDA_READY_Q.flags.writeable = False
#: Where the Panda's shoulder (joint 2) is in the base, and how far past it no TCP pose is
#: reachable (the 0.855 m of Franka's datasheet, to the flange, plus the hand's 0.107 m), m.
PANDA_SHOULDER_M = np.array([0.0, 0.0, 0.333])
PANDA_SHOULDER_M.flags.writeable = False
PANDA_MAX_REACH_M = 0.855 + 0.107
#: The fixed base's default handover spot (where the held object's centre goes when the command
#: names no person, and where the sim person's hand waits), base frame, m; read-only.
DEFAULT_HANDOVER_POSITION_M = np.array([0.5, 0.0, 0.45])
DEFAULT_HANDOVER_POSITION_M.flags.writeable = False

#: The motions around a grasp, m: the pre-grasp this far back along the approach axis, the lift this
#: high above the grasp, the retreat from the handover pose this far (see the bridge's plan source).
PREGRASP_OFFSET_M = 0.10
LIFT_M = 0.12
RETREAT_OFFSET_M = 0.15


def offset_along_approach(T_world_grasp: np.ndarray, back_m: float) -> np.ndarray:
    """Gripper pose(s) ``T_world_grasp`` (..., 4, 4) moved ``back_m`` against their approach axis z
    (the pre-grasp is the grasp moved :data:`PREGRASP_OFFSET_M`); a new float64 array."""
    out = np.array(T_world_grasp, dtype=np.float64)
    out[..., :3, 3] -= back_m * out[..., :3, 2]
    return out


def lift_pose(T_world_grasp: np.ndarray, up_m: float = LIFT_M) -> np.ndarray:
    """The gripper pose (4, 4) ``up_m`` straight above the grasp ``T_world_grasp``, orientation kept."""
    out = np.array(T_world_grasp, dtype=np.float64)
    out[2, 3] += up_m
    return out


@dataclass(frozen=True)
class ParallelJawHand:
    """A two-finger parallel-jaw gripper, metres, in the grasp frame (origin = the TCP between the
    pads, z approach, y closing).

    The closing region is ``|x| < finger_breadth_m / 2``, ``z in [tip_z_m - finger_length_m,
    tip_z_m]``, ``|y| < width / 2``; each finger is a box of ``finger_thickness_m`` outside it; the
    palm a box of ``palm_size_m`` (x, y, z) behind the finger base. The TCP sits ``tcp_from_flange_m``
    in front of the arm's flange.
    """

    max_width_m: float = 0.08
    min_width_m: float = 0.002
    width_margin_m: float = 0.01
    tip_z_m: float = 0.0095
    finger_length_m: float = 0.0545
    finger_breadth_m: float = 0.022
    finger_thickness_m: float = 0.02
    palm_size_m: tuple[float, float, float] = (0.06, 0.20, 0.06)
    tcp_from_flange_m: float = 0.1034

    @property
    def finger_base_z_m(self) -> float:
        return self.tip_z_m - self.finger_length_m

    def finger_boxes(self, width_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes of the +y and -y fingers for openings (E,): two (E, 2, 3) arrays of (min, max) corners."""
        w = np.asarray(width_m, dtype=float)[:, None]
        bx, t = self.finger_breadth_m / 2, self.finger_thickness_m
        z0, z1 = self.finger_base_z_m, self.tip_z_m
        e = np.ones_like(w)
        plus = np.stack([np.hstack([-bx * e, w / 2, z0 * e]), np.hstack([bx * e, w / 2 + t, z1 * e])], axis=1)
        minus = np.stack([np.hstack([-bx * e, -w / 2 - t, z0 * e]), np.hstack([bx * e, -w / 2, z1 * e])], axis=1)
        return plus, minus

    def palm_box(self) -> np.ndarray:
        """(2, 3) min and max corners of the palm."""
        sx, sy, sz = self.palm_size_m
        z1 = self.finger_base_z_m
        return np.array([[-sx / 2, -sy / 2, z1 - sz], [sx / 2, sy / 2, z1]])

    def closing_region(self, points: np.ndarray, T_world_grasp: np.ndarray, width_m: float) -> np.ndarray:
        """(N,) bool: which of ``points`` (N, 3) world lie between the pads of the grasp ``T_world_grasp``
        (4, 4) opened to ``width_m``."""
        local = (np.asarray(points, dtype=float) - T_world_grasp[:3, 3]) @ T_world_grasp[:3, :3]
        return ((np.abs(local[:, 0]) < self.finger_breadth_m / 2) & (np.abs(local[:, 1]) < width_m / 2)
                & (local[:, 2] >= self.finger_base_z_m) & (local[:, 2] <= self.tip_z_m))

    def boxes(self, width_m: np.ndarray) -> np.ndarray:
        """(E, 3, 2, 3): the +y finger, the -y finger and the palm of each candidate."""
        plus, minus = self.finger_boxes(width_m)
        palm = np.broadcast_to(self.palm_box(), plus.shape)
        return np.stack([plus, minus, palm], axis=1)


#: The Franka hand. Dimensions read off the collision boxes of ``panda.urdf`` (example-robot-data):
#: the fingers are mounted 0.0584 m and the TCP (``panda_hand_tcp``) sits 0.1034 m in front of the
#: hand flange, the finger pads end 0.1129 m in front of it; finger breadth 22 mm, thickness up to
#: 26 mm from the pad face; the hand body is about 0.20 x 0.06 x 0.06 m behind the finger base;
#: it opens to 0.08 m.
FRANKA_HAND = ParallelJawHand()
