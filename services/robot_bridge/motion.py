"""The one path to the arm: authority, outage, gate, then the driver; and the supervisor that stops
motion when its commander goes stale or an offboard service leaves."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.drivers.base import ArmDriver, ArmState
from services.robot_bridge.events import EventLog
from services.robot_bridge.kinematics import panda_tcp_pose
from services.robot_bridge.safety import GateConfig, Verdict, authorize, check_trajectory
from services.robot_bridge.watchdog import ServiceWatch, Watchdog
from shared.errors import ErrorCode
from shared.signing import Verifier
from shared.wire.bridge import ServoPermit
from shared.wire.common import JointTrajectory


def servo_refusal(traj: JointTrajectory, permit: ServoPermit, admitted_id: str | None,
                  now_ns: int | None = None) -> Verdict:
    """Refuse a bridge-made segment unless ``permit`` is the one admitted for its plan
    (``admitted_id``: its signature id), valid now, and every sample's TCP lies in its workspace
    (within ``radius_m`` of ``centre_world``, above ``z_min_m``)."""
    now_ns = time.time_ns() if now_ns is None else now_ns
    if permit.signature is None or admitted_id != permit.signature.id or traj.plan_id != permit.plan_id:
        return Verdict.refuse(ErrorCode.NOT_THE_PLANNER, f"no admitted servo permit for plan {traj.plan_id}")
    if now_ns > permit.valid_until_ns:
        return Verdict.refuse(ErrorCode.TRAJECTORY_EXPIRED, "the servo permit expired")
    for i, q in enumerate(np.asarray(traj.q)):
        p = panda_tcp_pose(q)[:3, 3]
        off = float(np.linalg.norm(p - permit.centre_world))
        if off > permit.radius_m + 1e-6 or p[2] < permit.z_min_m - 1e-6:
            return Verdict.refuse(ErrorCode.OUT_OF_PERMITTED_WORKSPACE, f"sample {i}: the TCP leaves the permitted "
                                  f"workspace ({off:.3f} m from its centre, {p[2]:.3f} m high)", sample=i)
    return Verdict(True)


@dataclass(frozen=True)
class MotionConfig:
    """``command_timeout_s``: longest silence of the commander; ``keepalive_s``: how far ahead the
    driver is allowed to keep moving on its own (it stops by itself past it)."""

    gate: GateConfig = field(default_factory=GateConfig)
    command_timeout_s: float = 0.5
    keepalive_s: float = 0.25
    supervise_period_s: float = 0.02


class MotionController:
    """Submits trajectories to the arm through every check and supervises them while they run.
    ``verifier`` holds the planner's public key (without one, no trajectory is accepted)."""

    def __init__(self, arm: ArmDriver, robot: str, events: EventLog, watch: ServiceWatch,
                 config: MotionConfig | None = None, verifier: Verifier | None = None) -> None:
        self.arm = arm
        self.robot = robot
        self.events = events
        self.watch = watch
        self.config = config or MotionConfig()
        self.verifier = verifier or Verifier()
        self.watchdog = Watchdog(self.config.command_timeout_s)
        self._reported: tuple[str, str] | None = None
        self._label = ""
        #: plan id -> signature id of the servo permits admitted (:meth:`admit_permit`).
        self._permits: dict[str, str] = {}
        #: Trajectories started (planned and servo segments).
        self.segments = 0

    def submit(self, traj: JointTrajectory, *, key: str, source: str, commander: str) -> Verdict:
        """Start ``traj`` if it came on ``key`` signed by the planner and not started before, no watched
        service is gone and the gate passes it; a refusal is reported as a ``safety`` event and nothing
        moves. ``source`` (who the envelope says sent it) is only reported."""
        verdict = authorize(traj, key, self.robot, self.verifier, use=False)
        return self._gate_and_start(traj, verdict, key=key, source=source, commander=commander)

    def admit_permit(self, permit: ServoPermit, *, key: str, plan_id: str) -> Verdict:
        """Take the planner's servo permit (:class:`ServoPermit`) for the plan ``plan_id`` being
        presented, that came on ``key``: of that plan, signed by the planner, on the planner's keys,
        unexpired, used once; afterwards :meth:`submit_servo` accepts the bridge's own segments of
        its plan until it expires. A refusal is reported as a ``safety`` event."""
        verdict = (authorize(permit, key, self.robot, self.verifier) if permit.plan_id == plan_id else
                   Verdict.refuse(ErrorCode.PERMIT_FOR_ANOTHER_PLAN, f"the servo permit is for plan {permit.plan_id}, "
                                  f"not {plan_id}", plan_id=plan_id))
        if verdict.ok:
            assert permit.signature is not None
            self._permits[permit.plan_id] = permit.signature.id
        else:
            self.events.emit("safety", f"servo permit refused: {verdict.reason}", node=permit.plan_id,
                             status=verdict.code, details={**verdict.details, "key": key})
        return verdict

    def submit_servo(self, traj: JointTrajectory, permit: ServoPermit, *, commander: str,
                     rebase: Callable[[ArmState], JointTrajectory | None] | None = None) -> Verdict:
        """Start a segment the bridge made itself (re-targeting) under an admitted ``permit``: of the
        permit's plan, before it expires, every sample's TCP inside its workspace; then the same
        outage check and gate as :meth:`submit`. ``rebase(state)`` remakes the segment from the
        arm's state read here (the arm moved while it was computed; the gate checks the entry from
        that state), ``None`` keeping ``traj``."""
        state = self.arm.state()
        if rebase is not None:
            traj = rebase(state) or traj
        verdict = servo_refusal(traj, permit, self._permits.get(permit.plan_id))
        return self._gate_and_start(traj, verdict, key="bridge/servo", source="robot-bridge", commander=commander,
                                    state=state)

    def _gate_and_start(self, traj: JointTrajectory, verdict: Verdict, *, key: str, source: str,
                        commander: str, state: ArmState | None = None) -> Verdict:
        if verdict.ok and self.watch.gone:
            verdict = Verdict.refuse(ErrorCode.OFFBOARD_OUTAGE, f"offboard services gone: {', '.join(self.watch.gone)}")
        if verdict.ok:
            state = self.arm.state() if state is None else state
            verdict = check_trajectory(traj, state.q, self.config.gate, qd_now=state.qd,
                                       interpolation=self.arm.interpolation,
                                       control_period_s=self.arm.control_period_s)
        if not verdict.ok:
            self.events.emit("safety", f"ignored: {verdict.reason}", node=traj.label or traj.plan_id,
                             status=verdict.code,
                             details={**verdict.details, "plan_id": traj.plan_id, "source": source, "key": key})
            return verdict
        if traj.signature is not None:
            self.verifier.use(traj.signature)  # checked unused just above, with no await in between
        self.arm.execute(traj, self.arm.now_s() + self.config.keepalive_s)
        self.watchdog.arm(commander)
        self._reported, self._label = None, traj.label
        if key != "bridge/servo":  # a servo segment every 0.1 s: its start is no news
            self.events.emit("motion", f"executing {traj.label or 'trajectory'} ({float(traj.t_s[-1]):.2f} s)",
                             node=traj.label, status="started", details={"plan_id": traj.plan_id, "source": source})
        self.segments += 1
        return verdict

    def feed(self, commander: str) -> bool:
        return self.watchdog.feed(commander)

    def stop(self, reason: str) -> None:
        """Stop now and hold position (no-op when nothing moves)."""
        if self.arm.state().motion == "moving":
            self.arm.stop(reason)
        self.supervise_once()

    def supervise_once(self) -> ArmState:
        """One supervision step: stop stale or outage-hit motion, extend the keepalive of the rest,
        report how the last motion ended."""
        state = self.arm.state()
        if state.motion == "moving":
            gone = self.watch.gone
            reason = self.watchdog.stale() or (f"offboard services gone: {', '.join(gone)}" if gone else None)
            if reason is None:
                self.arm.keepalive(self.arm.now_s() + self.config.keepalive_s)
                return state
            self.arm.stop(reason)
            self.events.emit("safety", reason, node=self._label, status="stopped", details={"plan_id": state.plan_id})
            state = self.arm.state()
        if state.motion in ("finished", "stopped") and self._reported != (state.plan_id, state.motion):
            self._reported = (state.plan_id, state.motion)
            self.watchdog.disarm()
            self.events.emit("motion", state.stop_reason or "reached the last point", node=self._label,
                             status=state.motion, details={"plan_id": state.plan_id})
        return state

    async def supervise(self) -> None:
        """Run :meth:`supervise_once` forever at ``supervise_period_s``."""
        while True:
            self.supervise_once()
            await asyncio.sleep(self.config.supervise_period_s)
