"""toppra trajectories through IK waypoints respect the Panda's limits at every sample."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.checks import PlannerInputError
from services.grasp_planner.trajectory import WaypointSpec, plan_trajectory
from shared.robot import PANDA_READY_Q
from shared.wire.planner import PlannerErrorCode


def pose(position, rotation=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0]) if rotation is None else rotation
    T[:3, 3] = position
    return T


GRASP = pose([0.5, 0.05, 0.08])
WAYPOINTS = [
    WaypointSpec("pregrasp", pose([0.5, 0.05, 0.18]), linear=False),
    WaypointSpec("grasp", GRASP),
    WaypointSpec("lift", pose([0.5, 0.05, 0.25])),
    WaypointSpec("handover", pose([0.55, 0.0, 0.5], np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])), linear=False),
]


@pytest.mark.parametrize("scale", [1.0, 0.3])
def test_trajectory_respects_the_limits_at_every_sample(kin, scale):
    plan = plan_trajectory(PANDA_READY_Q, WAYPOINTS, kin, velocity_scale=scale, acceleration_scale=scale,
                           sample_dt_s=0.005)
    vmax, amax = scale * kin.velocity_limits, scale * kin.acceleration_limits
    assert np.all(np.abs(plan.qd) <= vmax + 1e-9)
    assert np.all(np.abs(plan.qdd) <= amax + 1e-9)
    assert np.all(plan.q >= kin.lower) and np.all(plan.q <= kin.upper)
    assert np.all(np.diff(plan.t_s) > 0) and plan.t_s[0] == 0.0
    assert np.allclose(plan.q[0], PANDA_READY_Q) and np.allclose(plan.qd[[0, -1]], 0.0, atol=1e-6)
    # the samples are one smooth motion: velocities are the derivative of the positions
    numeric = np.gradient(plan.q, plan.t_s, axis=0)
    assert np.max(np.abs(numeric - plan.qd)[1:-1]) < 0.05 * vmax.max()
    assert plan.labels == ["pregrasp", "grasp", "lift", "handover"]
    assert np.all(np.diff(plan.waypoint_t_s) > 0) and np.isclose(plan.waypoint_t_s[-1], plan.t_s[-1])
    for w, q in zip(WAYPOINTS, plan.waypoint_q, strict=True):
        assert np.linalg.norm(kin.fk(q)[:3, 3] - w.T_world_grasp[:3, 3]) < 2e-3


def test_slower_limits_take_longer(kin):
    fast = plan_trajectory(PANDA_READY_Q, WAYPOINTS[:2], kin, velocity_scale=1.0, acceleration_scale=1.0)
    slow = plan_trajectory(PANDA_READY_Q, WAYPOINTS[:2], kin, velocity_scale=0.25, acceleration_scale=0.25)
    assert slow.t_s[-1] > 2.0 * fast.t_s[-1]


def test_linear_waypoints_follow_a_straight_line(kin):
    plan = plan_trajectory(PANDA_READY_Q, WAYPOINTS[:2], kin)
    start, end = plan.waypoint_t_s
    seg = (plan.t_s >= start) & (plan.t_s <= end)
    tcp = np.array([kin.fk(q)[:3, 3] for q in plan.q[seg]])
    off_line = np.linalg.norm(tcp[:, :2] - GRASP[:2, 3], axis=1)
    assert off_line.max() < 3e-3


def test_joint_waypoints_and_errors(kin):
    q_goal = PANDA_READY_Q + 0.3
    plan = plan_trajectory(PANDA_READY_Q, [WaypointSpec("home", q=q_goal)], kin)
    assert np.allclose(plan.q[-1], q_goal, atol=1e-6)
    with pytest.raises(PlannerInputError) as err:
        plan_trajectory(PANDA_READY_Q, [WaypointSpec("far", pose([1.5, 0.0, 0.3]), linear=False)], kin)
    assert err.value.code == PlannerErrorCode.UNREACHABLE
    outside = PANDA_READY_Q.copy()
    outside[3] = 0.5  # joint 4 must stay below -0.0698
    with pytest.raises(PlannerInputError) as err:
        plan_trajectory(PANDA_READY_Q, [WaypointSpec("bad", q=outside)], kin)
    assert err.value.code == PlannerErrorCode.JOINT_LIMITS
    still = plan_trajectory(PANDA_READY_Q, [WaypointSpec("stay", q=PANDA_READY_Q)], kin)
    assert len(still.t_s) == 2 and np.allclose(still.qd, 0.0)
