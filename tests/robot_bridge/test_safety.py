"""The safety gate and the motion authority: known refusals, each with its code."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.robot_bridge.drivers.sim import PANDA_READY_Q
from services.robot_bridge.safety import PANDA_LIMITS, GateCode, GateConfig, authorize, check_trajectory
from shared.wire.common import JointTrajectory
from tests.robot_bridge.scripted import Q_PERSON, min_jerk

GATE = GateConfig()


def with_arrays(traj: JointTrajectory, **arrays: np.ndarray) -> JointTrajectory:
    """A copy with some arrays replaced, bypassing the wire validation (as a buggy driver-side caller could)."""
    return traj.model_copy(update={k: np.array(v) for k, v in arrays.items()})


@pytest.fixture
def good() -> JointTrajectory:
    return min_jerk(PANDA_READY_Q, Q_PERSON, 0.2)


def test_a_trajectory_within_limits_starting_here_passes(good: JointTrajectory) -> None:
    assert check_trajectory(good, PANDA_READY_Q, GATE).ok


def test_joint_position_limit_is_refused(good: JointTrajectory) -> None:
    q = good.q.copy()
    q[:, 3] = np.linspace(PANDA_READY_Q[3], -0.01, len(q))  # joint 4 must stay below -0.0698
    verdict = check_trajectory(with_arrays(good, q=q), PANDA_READY_Q, GATE)
    assert (verdict.ok, verdict.code, verdict.details["joint"]) == (False, GateCode.JOINT_LIMIT, "panda_joint4")


def test_velocity_limit_is_refused(good: JointTrajectory) -> None:
    qd = good.qd.copy()
    qd[5, 0] = PANDA_LIMITS.qd_max[0] * 1.2
    verdict = check_trajectory(with_arrays(good, qd=qd), PANDA_READY_Q, GATE)
    assert (verdict.code, verdict.details["sample"]) == (GateCode.VELOCITY_LIMIT, "5")


def test_a_jump_the_sampled_velocities_hide_is_refused() -> None:
    fast = min_jerk(PANDA_READY_Q, Q_PERSON, 0.2)
    hidden = with_arrays(fast, t_s=fast.t_s / 4, qd=fast.qd / 10, qdd=fast.qdd / 100)  # same path, 4x faster
    verdict = check_trajectory(hidden, PANDA_READY_Q, GATE)
    assert verdict.code == GateCode.VELOCITY_LIMIT and "between samples" in verdict.reason


def test_acceleration_limit_is_refused(good: JointTrajectory) -> None:
    qdd = good.qdd.copy()
    qdd[3, 1] = -PANDA_LIMITS.qdd_max[1] * 1.5
    assert check_trajectory(with_arrays(good, qdd=qdd), PANDA_READY_Q, GATE).code == GateCode.ACCELERATION_LIMIT


@pytest.mark.parametrize("field", ["q", "qd", "qdd", "t_s"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_is_refused(good: JointTrajectory, field: str, bad: float) -> None:
    values = getattr(good, field).copy()
    values[len(values) // 2] = bad  # the wire validation would refuse this; the gate must too
    verdict = check_trajectory(with_arrays(good, **{field: values}), PANDA_READY_Q, GATE)
    assert verdict.code == GateCode.NOT_FINITE


def test_a_trajectory_far_from_the_current_state_is_refused(good: JointTrajectory) -> None:
    q_now = PANDA_READY_Q + np.array([0, 0, 0, 0, 0.2, 0, 0])
    verdict = check_trajectory(good, q_now, GATE)
    assert verdict.code == GateCode.DISCONTINUOUS and verdict.details["start_error_rad"] == "0.2000"
    assert check_trajectory(good, PANDA_READY_Q + 0.01, GATE).ok  # within the 0.05 rad tolerance


def test_an_expired_trajectory_is_refused(good: JointTrajectory) -> None:
    expired = good.model_copy(update={"valid_until_ns": time.time_ns() - 1_000_000})
    verdict = check_trajectory(expired, PANDA_READY_Q, GATE)
    assert verdict.code == GateCode.EXPIRED
    assert check_trajectory(good, PANDA_READY_Q, GATE, now_ns=good.valid_until_ns + 1).code == GateCode.EXPIRED


def test_malformed_trajectories_are_refused(good: JointTrajectory) -> None:
    assert check_trajectory(good.model_copy(update={"joint_names": ["a"] * 7}), PANDA_READY_Q, GATE).code == \
        GateCode.BAD_TRAJECTORY
    assert check_trajectory(with_arrays(good, q=good.q[:, :6]), PANDA_READY_Q, GATE).code == GateCode.BAD_TRAJECTORY
    t = good.t_s.copy()
    t[4] = t[3]
    assert check_trajectory(with_arrays(good, t_s=t), PANDA_READY_Q, GATE).code == GateCode.BAD_TRAJECTORY


def test_only_the_planner_on_its_keys_may_command_motion() -> None:
    execute = "aft/r1/robot-bridge/rpc/execute"
    assert authorize(execute, "grasp-planner/a1", "r1").ok
    assert authorize("aft/r1/grasp-planner/rpc/plan_trajectory", "grasp-planner/a1", "r1").ok
    for key, src in [(execute, "cli/x"), (execute, ""), (execute, "grasp-planner-evil/x"),
                     ("aft/r1/robot-bridge/rpc/handover", "grasp-planner/a1"),
                     ("aft/r2/robot-bridge/rpc/execute", "grasp-planner/a1"),
                     ("aft/r1/perception/rpc/segment", "grasp-planner/a1")]:
        verdict = authorize(key, src, "r1")
        assert (verdict.ok, verdict.code) == (False, GateCode.NOT_THE_PLANNER), (key, src)
