"""Rotation helpers shared by the services and the shape generator (pure numpy)."""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of ``v`` (3,): ``skew(v) @ w == np.cross(v, w)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation (3, 3) by ``angle`` rad about ``axis`` (3,), any non-zero length."""
    K = skew(np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` (3,) onto direction ``b`` (3,); a half turn
    about an axis orthogonal to ``a`` when they are opposite."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    c = float(a @ b)
    if c < -1 + 1e-9:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        return axis_angle(axis, np.pi)
    vx = skew(np.cross(a, b))
    return np.eye(3) + vx + vx @ vx / (1 + c)


#: REP 105 / franka_description frame names: the robot base (the world of every pose here), the
#: tool frame between the finger pads, and the colour camera's optical frame (REP 103: x right,
#: y down, z forward) as realsense2_camera names it.
BASE_FRAME = "panda_link0"
TOOL_FRAME = "panda_hand_tcp"
CAMERA_OPTICAL_FRAME = "camera_color_optical_frame"


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) ``[x, y, z, w]`` (ROS order) of a rotation (3, 3), with ``w >= 0``.

    Shepperd's method: the largest of the four diagonal combinations is taken as the pivot, so no
    division by a small number happens near a half turn."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    diag = np.array([R[0, 0], R[1, 1], R[2, 2], t])
    k = int(np.argmax(diag))
    if k == 3:
        w = np.sqrt(1.0 + t) / 2
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    else:
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        s = np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0)) * 2  # s = 4 |q_i|
        q = np.empty(4)
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[m] = (R[m, i] + R[i, m]) / s
        q[3] = (R[m, j] - R[j, m]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of a quaternion (4,) ``[x, y, z, w]`` of any non-zero length."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose_from_matrix(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), quaternion (4,) [x, y, z, w])`` of a rigid transform (4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), matrix_to_quaternion(T[:3, :3])


def matrix_from_pose(position: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """The rigid transform (4, 4) of a position (3,) and a quaternion (4,) ``[x, y, z, w]``."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion_xyzw)
    T[:3, 3] = position
    return T


def named_pose(T: np.ndarray, frame_id: str, child_frame_id: str, digits: int = 6) -> dict[str, object]:
    """A pose as ROS users name it: ``{frame_id, child_frame_id, position [x, y, z] (m),
    orientation [x, y, z, w]}``: where ``child_frame_id`` is, expressed in ``frame_id``."""
    p, q = pose_from_matrix(T)
    return {"frame_id": frame_id, "child_frame_id": child_frame_id,
            "position": np.round(p, digits).tolist(), "orientation": np.round(q, digits).tolist()}
