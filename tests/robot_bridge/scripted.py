"""A scripted plan source for the bridge's tests: minimum-jerk trajectories between fixed
configurations, signed with a test planner key, failures on demand. It stands where the pipeline
client stands in production."""

from __future__ import annotations

import atexit
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.robot_bridge.drivers.sim import panda_tcp_pose
from services.robot_bridge.safety import PANDA_LIMITS
from services.robot_bridge.tree import PlanFailed
from shared.robot import PANDA_JOINT_NAMES, PANDA_READY_Q
from shared.signing import Signer, Verifier, write_keypair
from shared.wire.bridge import (
    HandoverMotion,
    HandoverPlan,
    HeldObject,
    MotionHeartbeat,
    PlannedMotion,
    PlanRequest,
    PoseConstraint,
    ServoPermit,
)
from shared.wire.common import JointTrajectory

#: This test session's key pairs of the planner and the bridge (files as a deployment has them).
KEYS_DIR = Path(tempfile.mkdtemp(prefix="aft-test-keys-"))
atexit.register(shutil.rmtree, KEYS_DIR, True)
PLANNER_SIGNING_KEY, PLANNER_PUBLIC_KEY = write_keypair(KEYS_DIR, "planner-ed25519")
BRIDGE_SIGNING_KEY, BRIDGE_PUBLIC_KEY = write_keypair(KEYS_DIR, "bridge-ed25519")
PLANNER_SIGNER = Signer.from_file(PLANNER_SIGNING_KEY)


def planner_verifier() -> Verifier:
    """What the bridge verifies motion with: the test planner's public key, a fresh replay memory."""
    return Verifier.from_files([PLANNER_PUBLIC_KEY])


def heartbeat(plan_id: str, signer: Signer | None = PLANNER_SIGNER) -> MotionHeartbeat:
    """A heartbeat of ``plan_id`` signed by ``signer`` (default the planner's), valid for 1 s."""
    beat = MotionHeartbeat(plan_id=plan_id)
    return beat if signer is None else signer.signed(beat, valid_for_s=1.0)

PLANNER_SOURCE = "grasp-planner/test"
PLANNER_KEY = "aft/r1/grasp-planner/rpc/plan_trajectory"

Q_PREGRASP = PANDA_READY_Q + np.array([0.2, 0.25, 0.0, 0.2, 0.0, -0.05, 0.0])
Q_GRASP = Q_PREGRASP + np.array([0.0, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
Q_LIFT = Q_PREGRASP
Q_PERSON = PANDA_READY_Q + np.array([0.8, 0.1, 0.0, 0.3, 0.0, 0.1, 0.0])
Q_PRESENT = Q_PERSON + np.array([0.0, 0.15, 0.0, 0.2, 0.0, 0.0, 0.0])
#: Where the scripted person's hand is: 10 cm beyond the presented TCP.
HAND_WORLD = panda_tcp_pose(Q_PRESENT)[:3, 3] + np.array([0.0, 0.1, 0.0])
#: The held object of the re-targeting tests: its centre 5 cm past the TCP, the person's part 6 cm
#: beside it along the gripper's x.
HELD = HeldObject(centre_grip=np.array([0.0, 0.0, 0.05]), human_area_grip=np.array([0.06, 0.0, 0.05]))


def servo_permit(plan_id: str, signer: Signer | None = PLANNER_SIGNER, radius_m: float = 0.4,
                 valid_for_s: float = 60.0) -> ServoPermit:
    """A permit to follow the hand around :data:`HAND_WORLD`, signed by ``signer``."""
    permit = ServoPermit(plan_id=plan_id, centre_world=HAND_WORLD, radius_m=radius_m, z_min_m=0.05,
                         valid_until_ns=time.time_ns() + int(valid_for_s * 1e9))
    return permit if signer is None else signer.signed(permit, valid_until_ns=permit.valid_until_ns)


def min_jerk(q0: np.ndarray, q1: np.ndarray, duration_s: float = 0.2, n: int = 21, *, plan_id: str = "p",
             label: str = "", valid_for_s: float = 30.0, signer: Signer | None = PLANNER_SIGNER) -> JointTrajectory:
    """A rest-to-rest minimum-jerk trajectory, slowed down as needed to stay within the Panda limits,
    signed by ``signer`` (default the test planner; ``None``: unsigned)."""
    dq = np.asarray(q1, dtype=np.float64) - np.asarray(q0, dtype=np.float64)
    a = np.abs(dq)
    duration_s = max(duration_s, float((1.875 * a / PANDA_LIMITS.qd_max).max()) * 1.05,
                     float(np.sqrt(5.7735 * a / PANDA_LIMITS.qdd_max).max()) * 1.05)
    t = np.linspace(0.0, duration_s, n)
    s = t / duration_s
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    acc = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    traj = JointTrajectory(plan_id=plan_id, joint_names=list(PANDA_JOINT_NAMES), t_s=t,
                           q=q0 + pos[:, None] * dq, qd=vel[:, None] * dq, qdd=acc[:, None] * dq,
                           valid_until_ns=time.time_ns() + int(valid_for_s * 1e9), label=label)
    return traj if signer is None else signer.signed(traj, valid_until_ns=traj.valid_until_ns)


@dataclass
class ScriptedPlanSource:
    """Plans the fixed configurations above from the robot's actual start; the first ``fail_plans``
    plan requests fail (retryable), as do all of them while ``always_fail``."""

    fail_plans: int = 0
    always_fail: bool = False
    retryable: bool = True
    #: Seconds the trajectories of a plan stay valid.
    valid_for_s: float = 30.0
    source: str = PLANNER_SOURCE
    key: str = PLANNER_KEY
    duration_s: float = 0.2
    signer: Signer | None = PLANNER_SIGNER
    #: The plans' grasps leave the person's part free (else they hold the handle, a compromise).
    task_compliant: bool = True
    #: Plans carry a servo permit (signed by ``permit_signer``) and the held object: follow the hand.
    follow: bool = False
    permit_signer: Signer | None = PLANNER_SIGNER
    constraints: list[PoseConstraint] = field(default_factory=list)
    plan_calls: int = 0
    handover_calls: int = 0
    motion_calls: int = 0
    requests: list[PlanRequest] = field(default_factory=list)

    async def plan(self, request: PlanRequest) -> HandoverPlan:
        self.plan_calls += 1
        self.requests.append(request)
        if self.always_fail or self.plan_calls <= self.fail_plans:
            raise PlanFailed("UNAVAILABLE", f"scripted failure {self.plan_calls}", retryable=self.retryable)
        pid = f"plan-{self.plan_calls}"
        d, v, signer = self.duration_s, self.valid_for_s, self.signer

        def leg(q0: np.ndarray, q1: np.ndarray, label: str) -> JointTrajectory:
            return min_jerk(q0, q1, d, plan_id=pid, label=label, valid_for_s=v, signer=signer)

        return HandoverPlan(
            plan_id=pid, T_world_grasp=panda_tcp_pose(Q_GRASP), width_m=0.03,
            T_world_handover=panda_tcp_pose(Q_PERSON),
            approach=leg(request.q_start, Q_PREGRASP, "approach"), grasp=leg(Q_PREGRASP, Q_GRASP, "grasp"),
            lift=leg(Q_GRASP, Q_LIFT, "lift"), to_person=leg(Q_LIFT, Q_PERSON, "to_person"),
            source=self.source, key=self.key, task_compliant=self.task_compliant,
            robot_holds="" if self.task_compliant else "handle",
            held=HELD if self.follow or self.constraints else None, constraints=self.constraints,
            servo_permit=servo_permit(pid, self.permit_signer) if self.follow else None)

    async def plan_handover(self, plan: HandoverPlan, q_start: np.ndarray, hand_world: np.ndarray) -> HandoverMotion:
        self.handover_calls += 1
        d = self.duration_s
        return HandoverMotion(present=min_jerk(q_start, Q_PRESENT, d, plan_id=plan.plan_id, label="present",
                                              signer=self.signer),
                              retreat=min_jerk(Q_PRESENT, Q_PERSON, d, plan_id=plan.plan_id, label="retreat",
                                              signer=self.signer),
                              T_world_handover=panda_tcp_pose(Q_PRESENT), source=self.source, key=self.key)

    async def plan_motion(self, q_start: np.ndarray, q_goal: np.ndarray, label: str) -> PlannedMotion:
        self.motion_calls += 1
        return PlannedMotion(trajectory=min_jerk(q_start, q_goal, self.duration_s, plan_id=f"rest-{self.motion_calls}",
                                                 label=label, signer=self.signer), source=self.source, key=self.key)
