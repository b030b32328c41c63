"""The bridge's numpy Panda kinematics: Franka's ready pose, the Jacobian against finite
differences, IK round trips from nearby seeds."""

from __future__ import annotations

import numpy as np

from services.robot_bridge.kinematics import panda_ik, panda_jacobian, panda_tcp_pose, rotation_error
from shared.geometry import axis_angle
from shared.robot import PANDA_READY_Q


def test_ready_pose_tcp_is_franka_s() -> None:
    # panda_hand_tcp at the ready configuration: 0.307 m in front, 0.487 m up, pointing down
    T = panda_tcp_pose(PANDA_READY_Q)
    assert np.allclose(T[:3, 3], [0.3069, 0.0, 0.4866], atol=5e-4)
    assert np.allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_jacobian_matches_finite_differences() -> None:
    q = PANDA_READY_Q + np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.2, 0.5])
    T, J = panda_jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        T2 = panda_tcp_pose(q + dq)
        assert np.allclose(J[:3, i], (T2[:3, 3] - T[:3, 3]) / eps, atol=1e-5)
        assert np.allclose(J[3:, i], rotation_error(T2[:3, :3], T[:3, :3]) / eps, atol=1e-5)


def test_rotation_error_known_answers() -> None:
    R = axis_angle(np.array([0.0, 0.0, 1.0]), 0.3)
    assert np.allclose(rotation_error(R, np.eye(3)), [0.0, 0.0, 0.3])
    half = axis_angle(np.array([1.0, 0.0, 0.0]), np.pi)
    assert np.isclose(np.linalg.norm(rotation_error(half, np.eye(3))), np.pi)


def test_ik_recovers_poses_from_a_nearby_seed() -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):
        q_true = PANDA_READY_Q + rng.uniform(-0.4, 0.4, 7)
        result = panda_ik(panda_tcp_pose(q_true), q_true + rng.uniform(-0.15, 0.15, 7))
        assert result.success, result
        assert np.allclose(panda_tcp_pose(result.q)[:3, 3], panda_tcp_pose(q_true)[:3, 3], atol=1e-3)


def test_ik_reports_an_unreachable_pose() -> None:
    T = panda_tcp_pose(PANDA_READY_Q)
    T[:3, 3] = [1.5, 0.0, 0.4]
    result = panda_ik(T, PANDA_READY_Q)
    assert not result.success and result.position_error_m > 0.3
