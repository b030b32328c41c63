"""The safety gate and the motion authority: known refusals, each with its code; the path between the
samples as the driver follows it; the planner's own toppra trajectories pass."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.robot_bridge.safety import (
    LIMIT_CODES,
    PANDA_LIMITS,
    GateCode,
    GateConfig,
    authorize,
    check_consistency,
    check_trajectory,
)
from shared.robot import PANDA_JOINT_NAMES, PANDA_READY_Q
from shared.signing import Signer, Verifier
from shared.wire.bridge import MotionHeartbeat
from shared.wire.common import JointTrajectory
from tests.robot_bridge.scripted import PLANNER_SIGNER, Q_PERSON, heartbeat, min_jerk, planner_verifier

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
    assert verdict.code == GateCode.VELOCITY_LIMIT and "path the driver follows" in verdict.reason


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


def test_only_the_planner_s_signature_on_its_keys_may_command_motion(good: JointTrajectory) -> None:
    execute = "aft/r1/robot-bridge/rpc/execute"
    verifier = planner_verifier()
    assert authorize(good, execute, "r1", verifier, use=False).ok
    assert authorize(good, "aft/r1/grasp-planner/rpc/plan_trajectory", "r1", verifier).ok
    assert authorize(good, execute, "r1", verifier).details["signature"] == "SIGNATURE_REPLAYED"  # used once
    assert authorize(heartbeat("p1"), "aft/r1/robot-bridge/stream/heartbeat", "r1", verifier).ok
    for key in ["aft/r1/robot-bridge/rpc/handover", "aft/r2/robot-bridge/rpc/execute",
                "aft/r1/perception/rpc/segment"]:
        verdict = authorize(min_jerk(PANDA_READY_Q, Q_PERSON), key, "r1", verifier)
        assert (verdict.ok, verdict.code) == (False, GateCode.NOT_THE_PLANNER), key
    forged = {"other key": min_jerk(PANDA_READY_Q, Q_PERSON, signer=Signer.generate()),
              "unsigned": min_jerk(PANDA_READY_Q, Q_PERSON, signer=None),
              "altered": with_arrays(min_jerk(PANDA_READY_Q, Q_PERSON), q=good.q + 0.01),
              "unsigned heartbeat": MotionHeartbeat(plan_id="p1"),
              "heartbeat by another key": heartbeat("p1", Signer.generate())}
    codes = {name: authorize(m, execute, "r1", verifier).details.get("signature") for name, m in forged.items()}
    assert codes == {"other key": "SIGNATURE_UNKNOWN_KEY", "unsigned": "SIGNATURE_MISSING",
                     "altered": "SIGNATURE_INVALID", "unsigned heartbeat": "SIGNATURE_MISSING",
                     "heartbeat by another key": "SIGNATURE_UNKNOWN_KEY"}
    # a signature is the planner's only for what it signed: moved onto another trajectory, it fails
    assert authorize(min_jerk(PANDA_READY_Q, Q_PERSON).model_copy(update={"signature": good.signature}),
                     execute, "r1", planner_verifier()).details["signature"] == "SIGNATURE_INVALID"


def test_a_bridge_without_the_planner_s_key_refuses_all_motion(good: JointTrajectory) -> None:
    verdict = authorize(good, "aft/r1/robot-bridge/rpc/execute", "r1", Verifier())
    assert (verdict.code, verdict.details["signature"]) == (GateCode.NOT_THE_PLANNER, "SIGNATURE_NO_TRUSTED_KEY")


def test_an_expired_signature_is_refused_as_an_expired_trajectory() -> None:
    stale = min_jerk(PANDA_READY_Q, Q_PERSON, valid_for_s=-1.0)
    verdict = authorize(stale, "aft/r1/robot-bridge/rpc/execute", "r1", planner_verifier())
    assert (verdict.code, verdict.details["signature"]) == (GateCode.EXPIRED, "SIGNATURE_EXPIRED")


# --------------------------------------------------------------------------------------------------
# the path between the samples (issue 16)
# --------------------------------------------------------------------------------------------------


def trajectory(t_s: list[float] | np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray | None = None,
               plan_id: str = "between") -> JointTrajectory:
    """A signed trajectory from arrays (N, 7); ``qdd`` zero unless given."""
    q, qd = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
    traj = JointTrajectory(plan_id=plan_id, joint_names=list(PANDA_JOINT_NAMES), t_s=np.asarray(t_s, np.float64),
                           q=q, qd=qd, qdd=np.zeros_like(q) if qdd is None else np.asarray(qdd, np.float64),
                           valid_until_ns=time.time_ns() + 30 * 10**9)
    return PLANNER_SIGNER.signed(traj, valid_until_ns=traj.valid_until_ns)


def between_samples() -> dict[str, JointTrajectory]:
    """Five trajectories within every limit at each sample whose path is not: the issue's two and
    three more, at the ready pose."""
    q0, rest, unit = PANDA_READY_Q, np.zeros(7), np.eye(7)
    out: dict[str, JointTrajectory] = {}
    # issue 16: equal ends 8 s apart, panda_joint1 at +2.1 then -2.1 rad/s: the sim drove it to 4.20 rad
    out["issue: overshoot"] = trajectory([0.0, 8.0], [q0, q0], [rest + 2.1 * unit[0], rest - 2.1 * unit[0]])
    # issue 16: zig-zag of 0.02 rad every 10 ms with qd = qdd = 0 (1.36x velocity, 75x acceleration)
    t = np.arange(41) * 0.01
    zig = np.tile(q0, (41, 1))
    zig[1::2, 0] += 0.02
    out["issue: zig-zag"] = trajectory(t, zig, np.zeros_like(zig))
    # a turn-around near joint 4's upper limit (-0.0698 rad) at 1.5 rad/s: the path passes it
    q_near = q0.copy()
    q_near[3] = -0.15
    ramp = np.array([q0, q_near, q_near, q0])
    v = np.zeros((4, 7))
    v[1, 3], v[2, 3] = 1.5, -1.5
    out["turn past a joint limit"] = trajectory([0.0, 1.8, 2.3, 4.1], ramp, v)
    # a velocity step between consistent samples: the cubic between them accelerates at 50 rad/s^2
    q1 = q0 + 0.01 * unit[1]
    out["acceleration between samples"] = trajectory([0.0, 0.02, 0.5], [q0, q1, q1 + 0.24 * unit[1]],
                                                     [rest, unit[1], rest])
    # bang-bang at 6 rad/s^2 on joint 2 (limit 7.5): consistent samples every 10 ms, acceleration
    # within limits at each, but it flips to -6 at one sample: 12 rad/s^2 in 1 ms (limit 3750 rad/s^3)
    n, h, a = 21, 0.01, 6.0
    tt = np.arange(2 * n - 1) * h
    acc = np.where(tt < (n - 1) * h, a, -a)
    vv = np.where(tt < (n - 1) * h, a * tt, a * (2 * (n - 1) * h - tt))
    half = a * ((n - 1) * h) ** 2 / 2
    qq = np.where(tt < (n - 1) * h, a * tt**2 / 2, 2 * half - a * (2 * (n - 1) * h - tt) ** 2 / 2)
    bang = np.tile(q0, (len(tt), 1))
    bang[:, 1] += qq
    dv, da = np.zeros_like(bang), np.zeros_like(bang)
    dv[:, 1], da[:, 1] = vv, acc
    out["jerk between samples"] = trajectory(tt, bang, dv, da)
    return out


@pytest.mark.parametrize("name", list(between_samples()))
def test_within_limits_at_every_sample_but_not_between_is_refused_with_a_limit_code(name: str) -> None:
    traj = between_samples()[name]
    lim = PANDA_LIMITS
    within = ((traj.q >= lim.q_min) & (traj.q <= lim.q_max) & (np.abs(traj.qd) <= lim.qd_max)
              & (np.abs(traj.qdd) <= lim.qdd_max))
    assert within.all(), "the samples themselves are within the limits"
    verdict = check_trajectory(traj, PANDA_READY_Q, GATE)
    assert not verdict.ok and verdict.code in LIMIT_CODES, verdict
    expected = {"issue: overshoot": GateCode.JOINT_LIMIT, "issue: zig-zag": GateCode.VELOCITY_LIMIT,
                "turn past a joint limit": GateCode.JOINT_LIMIT,
                "acceleration between samples": GateCode.ACCELERATION_LIMIT,
                "jerk between samples": GateCode.JERK_LIMIT}[name]
    assert verdict.code == expected, verdict.reason


def test_the_issue_s_figures_are_what_the_gate_reports() -> None:
    cases = between_samples()
    overshoot = check_trajectory(cases["issue: overshoot"], PANDA_READY_Q, GATE)
    assert overshoot.details["joint"] == "panda_joint1"
    assert float(overshoot.details["value"]) == pytest.approx(4.2, abs=1e-3)  # 1.3 rad past the limit
    zigzag = check_trajectory(cases["issue: zig-zag"], PANDA_READY_Q, GATE)
    assert zigzag.details["joint"] == "panda_joint1" and 1.3 < abs(float(zigzag.details["value"])) / 2.175 < 1.45


def test_samples_whose_derivatives_disagree_with_q_are_refused() -> None:
    # a driver interpolating with qd and qdd would follow another path than the one the gate checks
    dense = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0, n=201)  # 5 ms between samples
    assert check_trajectory(dense, PANDA_READY_Q, GATE).ok
    # wrong qd bends the cubic path itself (refused there, ACCELERATION_LIMIT); alone, the check says why
    verdict = check_consistency(dense.t_s, dense.q, dense.qd * 0.8, dense.qdd, GATE)
    assert verdict.code == GateCode.INCONSISTENT and "qd at samples" in verdict.reason
    assert check_trajectory(with_arrays(dense, qd=dense.qd * 0.8), PANDA_READY_Q, GATE).code in LIMIT_CODES
    finest = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0, n=1001)  # 1 ms: accelerations are pinned down too
    verdict = check_trajectory(with_arrays(finest, qdd=finest.qdd * 3), PANDA_READY_Q, GATE)
    assert verdict.code == GateCode.INCONSISTENT and "qdd at samples" in verdict.reason
    # within the bound a jerk-limited path allows (jerk_max h / 4 = 1.9 rad/s^2 here): accepted
    assert check_trajectory(with_arrays(finest, qdd=finest.qdd * 1.2), PANDA_READY_Q, GATE).ok


def test_a_trajectory_must_end_at_rest_and_start_from_the_arm_s_motion(good: JointTrajectory) -> None:
    qd = good.qd.copy()
    qd[-1, 0] = 0.5  # the driver holds the last point: a stop dead from 0.5 rad/s
    assert check_trajectory(with_arrays(good, qd=qd), PANDA_READY_Q, GATE).code in LIMIT_CODES
    moving = np.zeros(7)
    moving[0] = 1.0  # the arm moves at 1 rad/s; a trajectory from rest would stop it in one tick
    verdict = check_trajectory(good, PANDA_READY_Q, GATE, qd_now=moving)
    assert verdict.code == GateCode.ACCELERATION_LIMIT and float(verdict.details["t_s"]) <= 0.002


def test_the_path_is_checked_at_the_driver_s_rate_and_long_trajectories_are_refused(good: JointTrajectory) -> None:
    jerky = between_samples()["jerk between samples"]
    # a controller ticking every 4 ms sees the flip as 12 rad/s^2 in 4 ms: 3000 rad/s^3, within the limit
    assert check_trajectory(jerky, PANDA_READY_Q, GATE, control_period_s=0.004).ok
    long = with_arrays(good, t_s=good.t_s * 200)  # 145 s
    assert check_trajectory(long, PANDA_READY_Q, GATE).code == GateCode.BAD_TRAJECTORY


def test_the_planner_s_toppra_trajectories_pass() -> None:
    pytest.importorskip("toppra")
    pytest.importorskip("pinocchio")
    from services.grasp_planner.kinematics import panda
    from services.grasp_planner.trajectory import WaypointSpec, plan_trajectory

    kin = panda()
    rng = np.random.default_rng(7)
    scale = np.array([1.0, 0.5, 1.0, 0.5, 1.0, 0.5, 1.0])
    for k in range(6):
        q_start = np.clip(PANDA_READY_Q + rng.uniform(-0.6, 0.6, 7) * scale, kin.lower + 0.05, kin.upper - 0.05)
        q_goal = np.clip(PANDA_READY_Q + rng.uniform(-1.2, 1.2, 7) * scale, kin.lower + 0.05, kin.upper - 0.05)
        goal = (WaypointSpec("goal", q=q_goal) if k % 2 else
                WaypointSpec("goal", T_world_grasp=kin.fk(q_goal), linear=False))
        plan = plan_trajectory(q_start, [goal], kin)
        traj = trajectory(plan.t_s, plan.q, plan.qd, plan.qdd, plan_id=f"toppra-{k}")
        verdict = check_trajectory(traj, q_start, GATE)
        assert verdict.ok, (k, verdict)
