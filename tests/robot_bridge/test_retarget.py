"""Re-targeting decisions on known answers: the presentation pose puts the human area at the palm
facing it (only yawing an upright object), steps are bounded, the workspace and reach pause it, a
lost hand holds, then retreats; every segment passes the gate and the permit's workspace."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_bridge.hand import HandObservation
from services.robot_bridge.kinematics import panda_tcp_pose, rotation_error
from services.robot_bridge.motion import servo_refusal
from services.robot_bridge.retarget import (
    RetargetConfig,
    Retargeter,
    presentation_pose,
    presented_point_grip,
    step_toward,
)
from services.robot_bridge.safety import GateConfig, check_trajectory
from shared.object_state import tilt_deg
from shared.wire.bridge import PoseConstraint
from tests.robot_bridge.scripted import HAND_WORLD, HELD, Q_PERSON, servo_permit

UPRIGHT = PoseConstraint(kind="upright", bound_deg=15.0, axis_grip=np.array([0.0, 0.0, -1.0]))


def hand(position: np.ndarray, normal: np.ndarray | None = None, age_s: float = 0.0) -> HandObservation:
    return HandObservation(np.asarray(position, dtype=np.float64), normal, age_s)


def test_the_human_area_lands_on_the_palm_facing_it() -> None:
    T_now = panda_tcp_pose(Q_PERSON)
    palm = HAND_WORLD + np.array([0.03, -0.02, 0.01])
    normal = np.array([-1.0, 0.0, -0.5]) / np.linalg.norm([-1.0, 0.0, -0.5])  # palm toward the robot, up a bit
    T = presentation_pose(T_now, HELD, palm, normal, [])
    p_grip, u_grip = presented_point_grip(HELD)
    assert np.allclose(T[:3, :3] @ p_grip + T[:3, 3], palm)
    assert np.allclose(T[:3, :3] @ u_grip, -normal)  # the person's part faces into the palm
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


def test_an_upright_object_only_yaws() -> None:
    T_now = panda_tcp_pose(Q_PERSON)
    up_grip = T_now[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # upright now
    upright = PoseConstraint(kind="upright", bound_deg=15.0, axis_grip=up_grip)
    normal = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2)  # facing it fully would tilt it 45 deg
    T = presentation_pose(T_now, HELD, HAND_WORLD, normal, [upright])
    assert tilt_deg(T, up_grip) < 1e-6
    free = presentation_pose(T_now, HELD, HAND_WORLD, normal, [])
    assert tilt_deg(free, up_grip) > 15.0


def test_steps_are_bounded() -> None:
    A = np.eye(4)
    B = np.eye(4)
    B[:3, 3] = [0.3, 0.0, 0.0]
    S = step_toward(A, B, 0.08, 25.0)
    assert np.allclose(S[:3, 3], [0.08, 0.0, 0.0])
    B[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg yaw
    S = step_toward(A, B, 1.0, 30.0)
    assert np.isclose(np.degrees(np.linalg.norm(rotation_error(S[:3, :3], A[:3, :3]))), 30.0)
    assert np.allclose(step_toward(A, A, 0.08, 25.0), A)


def retargeter(**config: object) -> Retargeter:
    return Retargeter(HELD, [], servo_permit("p", radius_m=0.3), Q_PERSON, RetargetConfig(**config))


def test_a_step_toward_the_hand_passes_the_gate_and_the_permit() -> None:
    r = retargeter()
    permit = r.permit
    target = HAND_WORLD + np.array([0.05, 0.05, 0.0])
    d = r.step(0.0, Q_PERSON, np.zeros(7), np.zeros(7), hand(target), moving=False)
    assert d.action == "move" and d.trajectory is not None
    assert check_trajectory(d.trajectory, Q_PERSON, GateConfig()).ok
    assert servo_refusal(d.trajectory, permit, permit.signature.id if permit.signature else None).ok
    # not due again before its period; bounded steps until it holds at the hand, the human area on it
    assert not r.due(0.05)
    q_end = np.asarray(d.trajectory.q[-1])
    actions = []
    for k in range(1, 12):
        d = r.step(0.1 * k, q_end, np.zeros(7), np.zeros(7), hand(target), moving=False)
        actions.append(d.action)
        if d.action == "hold":
            break
        assert d.action == "move" and d.trajectory is not None
        q_end = np.asarray(d.trajectory.q[-1])
    assert actions[-1] == "hold", actions
    presented = panda_tcp_pose(q_end) @ np.append(presented_point_grip(HELD)[0], 1.0)
    assert np.linalg.norm(presented[:3] - target) < 2e-3


def test_a_hand_outside_the_permitted_workspace_pauses() -> None:
    r = retargeter()
    d = r.step(0.0, Q_PERSON, np.zeros(7), np.zeros(7), hand(HAND_WORLD + np.array([0.0, 0.6, 0.0])), moving=False)
    assert d.action == "pause" and "permitted workspace" in d.reason and d.trajectory is None


def test_a_hand_out_of_reach_pauses() -> None:
    r = Retargeter(HELD, [], servo_permit("p", radius_m=0.6), Q_PERSON)
    far = HAND_WORLD + np.array([0.25, 0.25, 0.0])  # in the permit, beyond the arm
    d = r.step(0.0, Q_PERSON, np.zeros(7), np.zeros(7), hand(far), moving=False)
    assert d.action == "pause" and "out of reach" in d.reason


def test_a_lost_hand_holds_then_retreats_then_gives_up() -> None:
    r = retargeter(hand_timeout_s=0.3, retreat_after_s=1.0)
    q = Q_PERSON
    d = r.step(0.0, q, np.zeros(7), np.zeros(7), hand(HAND_WORLD + np.array([0.04, 0.0, 0.0])), moving=False)
    assert d.action == "move" and d.trajectory is not None
    q = np.asarray(d.trajectory.q[-1])
    assert r.step(0.5, q, np.zeros(7), np.zeros(7), hand(HAND_WORLD, age_s=0.5), moving=False).action == "lost"
    assert r.step(1.2, q, np.zeros(7), np.zeros(7), None, moving=False).action == "lost"
    d = r.step(1.6, q, np.zeros(7), np.zeros(7), None, moving=False)
    assert d.action == "retreat" and d.trajectory is not None
    assert np.allclose(d.trajectory.q[-1], Q_PERSON)
    assert r.step(1.7, q, np.zeros(7), np.zeros(7), None, moving=True).action == "retreat"
    assert r.step(3.0, Q_PERSON, np.zeros(7), np.zeros(7), None, moving=False).action == "gave_up"


def test_a_segment_that_would_tip_the_object_is_not_sent() -> None:
    up_now = panda_tcp_pose(Q_PERSON)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    upright = PoseConstraint(kind="upright", bound_deg=15.0, axis_grip=up_now)
    r = Retargeter(HELD, [upright], servo_permit("p"), Q_PERSON)
    q_tipped = Q_PERSON + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.6, 0.0])  # the wrist pitches it over
    traj, why = r.segment_to(Q_PERSON, np.zeros(7), np.zeros(7), q_tipped)
    assert traj is None and "upright" in why
    traj, _ = r.segment_to(q_tipped, np.zeros(7), np.zeros(7), Q_PERSON)  # back toward upright is allowed
    assert traj is not None


@pytest.mark.parametrize("bad", ["plan", "outside"])
def test_the_permit_check_refuses_other_plans_and_the_outside(bad: str) -> None:
    r = retargeter()
    permit = r.permit
    d = r.step(0.0, Q_PERSON, np.zeros(7), np.zeros(7), hand(HAND_WORLD + np.array([0.05, 0.0, 0.0])),
               moving=False)
    assert d.trajectory is not None
    traj = d.trajectory
    admitted = permit.signature.id if permit.signature else None
    if bad == "plan":
        traj = traj.model_copy(update={"plan_id": "another"})
        assert servo_refusal(traj, permit, admitted).code == "NOT_THE_PLANNER"
    else:
        small = servo_permit("p", radius_m=0.01)
        assert servo_refusal(traj, small, small.signature.id if small.signature else None).code == \
            "OUT_OF_PERMITTED_WORKSPACE"
