"""Servo segments: from a moving state to rest at the goal, inside the bounds, accepted by the
gate; refused (None) when the arm already moves faster than a segment may start."""

from __future__ import annotations

import numpy as np

from services.robot_bridge.safety import PANDA_LIMITS, GateConfig, check_trajectory
from services.robot_bridge.servo import ServoBounds, acceleration_bound, rest_segment
from shared.robot import PANDA_JOINT_NAMES, PANDA_READY_Q
from shared.wire.common import JointTrajectory


def as_trajectory(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> JointTrajectory:
    return JointTrajectory(plan_id="s", joint_names=list(PANDA_JOINT_NAMES), t_s=t, q=q, qd=qd, qdd=qdd,
                           valid_until_ns=2**62)


def test_segments_from_moving_states_end_at_rest_and_pass_the_gate() -> None:
    rng = np.random.default_rng(1)
    bounds = ServoBounds()
    amax = acceleration_bound(bounds)
    for _ in range(50):
        q0 = PANDA_READY_Q + rng.normal(0, 0.2, 7)
        qd0 = rng.uniform(-1, 1, 7) * 0.3 * PANDA_LIMITS.qd_max
        qdd0 = rng.uniform(-1, 1, 7) * amax
        q1 = q0 + rng.normal(0, 0.15, 7)
        seg = rest_segment(q0, qd0, qdd0, q1, bounds)
        assert seg is not None
        t, q, qd, qdd = seg
        assert np.allclose(q[0], q0) and np.allclose(qd[0], qd0) and np.allclose(qdd[0], qdd0)
        assert np.allclose(q[-1], q1) and not qd[-1].any() and not qdd[-1].any()
        assert (np.abs(qd) <= bounds.velocity_fraction * PANDA_LIMITS.qd_max + 1e-9).all()
        verdict = check_trajectory(as_trajectory(t, q, qd, qdd), q0, GateConfig(), qd_now=qd0)
        assert verdict.ok, verdict.reason


def test_a_rest_to_rest_segment_has_the_minimum_jerk_shape() -> None:
    q0 = PANDA_READY_Q
    seg = rest_segment(q0, np.zeros(7), np.zeros(7), q0 + 0.1)
    assert seg is not None
    t, q, _, _ = seg
    mid = len(t) // 2
    s = t[mid] / t[-1]
    assert np.allclose(q[mid] - q0, 0.1 * (10 * s**3 - 15 * s**4 + 6 * s**5))


def test_no_segment_when_the_arm_moves_faster_than_the_bounds() -> None:
    too_fast = np.full(7, 0.9) * PANDA_LIMITS.qd_max
    assert rest_segment(PANDA_READY_Q, too_fast, np.zeros(7), PANDA_READY_Q) is None
