"""Panda kinematics on the robot, numpy only: forward kinematics, the geometric Jacobian and a
damped-least-squares IK that starts from the current joints (re-targeting re-solves it at 10 Hz
for small steps, so a local solver that stays on the current branch is what is wanted).

Franka's published modified-DH parameters (Craig): ``T_{i-1,i} = RotX(alpha) TransX(a) RotZ(q_i)
TransZ(d)``, joint ``i`` turning about the z axis of frame ``i``; the TCP sits 0.1034 m past the
flange, turned -45 deg about z (``panda_hand_tcp``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.robot_bridge.safety import PANDA_LIMITS, JointLimits
from shared.robot import FRANKA_HAND

#: Panda modified-DH parameters (Craig): a, d, alpha per joint (Franka's published kinematics).
_PANDA_DH = np.array([
    [0.0, 0.333, 0.0], [0.0, 0.0, -np.pi / 2], [0.0, 0.316, np.pi / 2], [0.0825, 0.0, np.pi / 2],
    [-0.0825, 0.384, -np.pi / 2], [0.0, 0.0, np.pi / 2], [0.088, 0.0, np.pi / 2],
])
_FLANGE_D_M = 0.107


def _mdh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -d * sa],
                     [st * sa, ct * sa, ca, d * ca], [0.0, 0.0, 0.0, 1.0]])


_TCP = _mdh(0.0, _FLANGE_D_M, 0.0, 0.0) @ _mdh(0.0, FRANKA_HAND.tcp_from_flange_m, 0.0, -np.pi / 4)


_A, _D, _ALPHA = _PANDA_DH.T
_CA, _SA = np.cos(_ALPHA), np.sin(_ALPHA)


def _frames(q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """The joint frames 1..7 (each (4, 4)) and the TCP pose in the base (the seven link transforms
    built at once: this runs some hundred times per re-targeting step)."""
    ct, st = np.cos(q), np.sin(q)
    links = np.zeros((7, 4, 4))
    links[:, 0, 0], links[:, 0, 1], links[:, 0, 3] = ct, -st, _A
    links[:, 1, 0], links[:, 1, 1], links[:, 1, 2], links[:, 1, 3] = st * _CA, ct * _CA, -_SA, -_D * _SA
    links[:, 2, 0], links[:, 2, 1], links[:, 2, 2], links[:, 2, 3] = st * _SA, ct * _SA, _CA, _D * _CA
    links[:, 3, 3] = 1.0
    T, frames = links[0], [links[0]]
    for link in links[1:]:
        T = T @ link
        frames.append(T)
    return frames, T @ _TCP


def panda_tcp_pose(q: np.ndarray) -> np.ndarray:
    """Forward kinematics of the Panda: ``q`` (7,) rad -> (4, 4) pose of the hand's TCP in the base."""
    return _frames(np.asarray(q, dtype=np.float64))[1]


def panda_jacobian(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The TCP pose (4, 4) and the geometric Jacobian (6, 7) in the base frame (rows: linear, angular)."""
    frames, T = _frames(np.asarray(q, dtype=np.float64))
    F = np.stack(frames)
    z, r = F[:, :3, 2], T[:3, 3] - F[:, :3, 3]  # (7, 3) joint axes, joint -> TCP
    J = np.empty((6, 7))
    J[0], J[1], J[2] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1], z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2], \
        z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
    J[3:] = z.T
    return T, J


def rotation_error(R_goal: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (axis * angle, rad, base frame) that takes ``R`` onto ``R_goal``."""
    E = R_goal @ R.T
    angle = float(np.arccos(np.clip((np.trace(E) - 1.0) / 2.0, -1.0, 1.0)))
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if np.pi - angle < 1e-6:  # half turn: the axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(E) + 1.0) / 2.0, 0.0, None))
        k = int(np.argmax(axis))
        axis = (E[:, k] + np.eye(3)[k]) / 2.0
        return angle * axis / np.linalg.norm(axis)
    return angle * v / (2.0 * np.sin(angle))


@dataclass(frozen=True)
class IkResult:
    """``q`` (7,) rad; ``success`` when within the tolerances; the remaining errors."""

    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_deg: float
    iterations: int


def panda_ik(T_goal: np.ndarray, q_start: np.ndarray, *, limits: JointLimits = PANDA_LIMITS,
             max_iterations: int = 60, damping: float = 0.05, max_step_rad: float = 0.2,
             tolerance_m: float = 1e-3, tolerance_deg: float = 0.5, limit_margin_rad: float = 0.05) -> IkResult:
    """Damped least squares from ``q_start`` (7,) toward the TCP pose ``T_goal`` (4, 4), kept
    ``limit_margin_rad`` inside the joint limits; at most ``max_iterations`` steps of at most
    ``max_step_rad`` each, stopping early when it stalls (a joint limit holds it). Local: it stays on
    the branch of ``q_start``."""
    lo, hi = limits.q_min + limit_margin_rad, limits.q_max - limit_margin_rad
    q = np.minimum(np.maximum(np.array(q_start, dtype=np.float64), lo), hi)
    ep = er = np.inf
    damp = damping**2 * np.eye(6)
    history: list[float] = []
    for k in range(max_iterations + 1):
        T, J = panda_jacobian(q)
        e = np.concatenate([T_goal[:3, 3] - T[:3, 3], rotation_error(T_goal[:3, :3], T[:3, :3])])
        ep, er = float(np.sqrt(e[:3] @ e[:3])), float(np.degrees(np.sqrt(e[3:] @ e[3:])))
        history.append(ep + 0.1 * np.radians(er))
        # converged, out of iterations, or stalled (held by a joint limit): under 2 % better in 8 steps
        if ((ep <= tolerance_m and er <= tolerance_deg) or k == max_iterations
                or (k >= 8 and history[-1] > 0.98 * history[-9])):
            break
        dq = J.T @ np.linalg.solve(J @ J.T + damp, e)
        step = float(np.abs(dq).max())
        if step > max_step_rad:
            dq *= max_step_rad / step
        q = np.minimum(np.maximum(q + dq, lo), hi)
    return IkResult(q, ep <= tolerance_m and er <= tolerance_deg, ep, er, k)
