"""The ``sim`` driver set: a kinematic Panda-like 7-DoF arm, a gripper, a camera serving scene files,
and a scripted person. Deterministic, real time, numpy only.

The arm follows a trajectory exactly (:func:`~services.robot_bridge.interpolation.cubic_hermite`
through its samples of ``q`` and ``qd``, the interpolation the safety gate checks) and stops
dead where it is told to or where its keepalive deadline passes; the gripper moves at a fixed speed;
the person shows a hand some seconds after the robot starts looking, and pulls once the robot has
held still within reach of it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.robot_bridge.drivers.base import ArmState, Drivers, GripperState
from services.robot_bridge.drivers.person import Reach, random_reach
from services.robot_bridge.interpolation import cubic_hermite
from services.robot_bridge.kinematics import panda_tcp_pose
from shared.robot import DEFAULT_HANDOVER_POSITION_M, FRANKA_HAND, PANDA_JOINT_NAMES, PANDA_READY_Q
from shared.scene import SceneError, load_scene, scene_to_frame
from shared.wire.common import Frame, JointTrajectory


def _follow(traj: JointTrajectory, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the arm is, and how fast it moves, ``t`` s into ``traj``: (J,) rad and rad/s."""
    pos, vel, _ = cubic_hermite(traj.t_s, traj.q, traj.qd, np.array([t]))
    return pos[0], vel[0]


Clock = Callable[[], float]


@dataclass
class _Motion:
    traj: JointTrajectory
    t0_s: float
    hold_until_s: float


class SimArm:
    """A kinematic 7-DoF Panda: follows the commanded trajectory in time, stops dead on command or
    when its keepalive deadline passes."""

    joint_names = PANDA_JOINT_NAMES
    #: The sim evaluates the path at any time; the gate checks it at libfranka's 1 kHz.
    control_period_s = 1e-3
    interpolation = staticmethod(cubic_hermite)

    def __init__(self, q0: np.ndarray | None = None, clock: Clock = time.monotonic) -> None:
        self._clock = clock
        self._q = np.array(PANDA_READY_Q if q0 is None else q0, dtype=np.float64)
        self._motion: _Motion | None = None
        self._status: ArmState | None = None

    def now_s(self) -> float:
        return self._clock()

    def execute(self, traj: JointTrajectory, hold_until_s: float) -> None:
        self._settle(self.now_s())
        self._motion = _Motion(traj, self.now_s(), hold_until_s)

    def keepalive(self, hold_until_s: float) -> None:
        if self._motion is not None:
            self._motion.hold_until_s = max(self._motion.hold_until_s, hold_until_s)

    def stop(self, reason: str) -> None:
        now = self.now_s()
        self._settle(now)
        if self._motion is not None:
            self._freeze(now, reason)

    def state(self) -> ArmState:
        now = self.now_s()
        self._settle(now)
        if self._motion is None:
            assert self._status is None or self._status.motion != "moving"
            last = self._status
            return ArmState(now, self._q.copy(), np.zeros(len(self._q)), last.motion if last else "idle",
                            last.plan_id if last else "", last.stop_reason if last else "")
        m = self._motion
        q, qd = _follow(m.traj, now - m.t0_s)
        return ArmState(now, q, qd, "moving", m.traj.plan_id)

    def _settle(self, now: float) -> None:
        """Resolve what happened up to ``now``: the keepalive deadline or the end of the motion."""
        m = self._motion
        if m is None:
            return
        end = m.t0_s + float(m.traj.t_s[-1])
        if m.hold_until_s < min(now, end):
            self._freeze(m.hold_until_s, "keepalive deadline passed")
        elif now >= end:
            self._q = m.traj.q[-1].copy()
            self._status = ArmState(end, self._q.copy(), np.zeros(len(self._q)), "finished", m.traj.plan_id)
            self._motion = None

    def _freeze(self, t: float, reason: str) -> None:
        m = self._motion
        assert m is not None
        self._q, _ = _follow(m.traj, t - m.t0_s)
        self._status = ArmState(t, self._q.copy(), np.zeros(len(self._q)), "stopped", m.traj.plan_id, reason)
        self._motion = None


class SimGripper:
    """A parallel gripper moving at ``speed_m_s``; a grasp holds the object unless scripted to miss
    (the first ``miss_grasps`` grasps close on nothing)."""

    def __init__(self, max_width_m: float = FRANKA_HAND.max_width_m, speed_m_s: float = 0.1, miss_grasps: int = 0,
                 clock: Clock = time.monotonic) -> None:
        self.max_width_m = max_width_m
        self._speed = speed_m_s
        self._clock = clock
        self._misses_left = miss_grasps
        self._from_m = self._to_m = max_width_m
        self._t0 = self._t1 = clock()
        self._holding_when_done = False

    def _command(self, target_m: float, holding: bool) -> None:
        now = self._clock()
        current = self.state().width_m
        self._from_m, self._to_m = current, float(np.clip(target_m, 0.0, self.max_width_m))
        self._t0, self._t1 = now, now + abs(self._to_m - current) / self._speed
        self._holding_when_done = holding

    def move(self, width_m: float) -> None:
        self._command(width_m, holding=False)

    def grasp(self, width_m: float) -> None:
        miss = self._misses_left > 0
        self._misses_left -= int(miss)
        self._command(0.0 if miss else width_m, holding=not miss)

    def state(self) -> GripperState:
        now = self._clock()
        if now >= self._t1:
            return GripperState(self._to_m, False, self._holding_when_done)
        s = (now - self._t0) / (self._t1 - self._t0)
        return GripperState(self._from_m + s * (self._to_m - self._from_m), True, False)


class SceneCamera:
    """A camera that serves scene files (:mod:`shared.scene`); ``default_scene`` when none is named."""

    def __init__(self, default_scene: str | None = None) -> None:
        self.default_scene = default_scene

    def capture(self, scene: str | None = None) -> Frame:
        path = scene or self.default_scene
        if not path:
            raise SceneError("the sim camera has no scene: give one in the command or AFT_BRIDGE_SIM_SCENE")
        return scene_to_frame(load_scene(path), stamp_ns=time.time_ns(), camera="sim")


class ScriptedPerson:
    """A person whose hand appears at ``hand_world`` (3,) m ``appear_after_s`` after the robot first
    looks for it while holding the object, and who pulls the object once the robot has held still for
    ``pull_after_s`` with its TCP within ``reach_m`` of the hand. ``hand_world=None``: nobody comes.
    With a ``reach`` (:class:`.person.Reach`) the hand moves instead: the reach starts when the hand
    appears, detections are noisy (seeded by ``seed``), and the person pulls only once it is over."""

    def __init__(self, arm: SimArm, gripper: SimGripper, hand_world: np.ndarray | None,
                 appear_after_s: float = 0.5, pull_after_s: float = 0.5, reach_m: float = 0.35,
                 reach: Reach | None = None, seed: int = 0) -> None:
        self._arm, self._gripper = arm, gripper
        self.hand_world = None if hand_world is None else np.asarray(hand_world, dtype=np.float64)
        self.appear_after_s, self.pull_after_s, self.reach_m = appear_after_s, pull_after_s, reach_m
        self.reach = reach
        self._rng = np.random.default_rng(seed)
        self._looked_at: float | None = None
        self._still_since: float | None = None

    def _reach_s(self, now: float) -> float | None:
        """Seconds since the hand appeared, or ``None`` while it is not there."""
        if (self.hand_world is None and self.reach is None) or self._looked_at is None:
            return None
        t = now - self._looked_at - self.appear_after_s
        return t if t >= 0 else None

    def hand_now(self, now: float) -> np.ndarray | None:
        """Where the hand truly is (3,), or ``None`` while it is not there."""
        t = self._reach_s(now)
        if t is None:
            return None
        return self.reach.position(t) if self.reach is not None else self.hand_world

    def hand_position(self) -> np.ndarray | None:
        now = self._arm.now_s()
        if not self._gripper.state().holding:
            self._looked_at = None
            return None
        if self._looked_at is None:
            self._looked_at = now
        t = self._reach_s(now)
        if t is None:
            return None
        if self.reach is not None:
            return self.reach.observe(t, self._rng)
        assert self.hand_world is not None
        return self.hand_world.copy()

    def pulling(self) -> bool:
        state = self._arm.state()
        hand, t = self.hand_now(state.t_s), self._reach_s(state.t_s)
        near = (hand is not None and t is not None and (self.reach is None or t >= self.reach.end_s)
                and np.linalg.norm(panda_tcp_pose(state.q)[:3, 3] - hand) <= self.reach_m)
        if not near or state.motion == "moving" or not self._gripper.state().holding:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = state.t_s
        return state.t_s - self._still_since >= self.pull_after_s


def make_sim_drivers(scene: str | None = None, hand_world: np.ndarray | None = DEFAULT_HANDOVER_POSITION_M,
                     appear_after_s: float = 0.5, pull_after_s: float = 0.5, miss_grasps: int = 0,
                     gripper_speed_m_s: float = 0.1, q0: np.ndarray | None = None,
                     reach_seed: int | None = None) -> Drivers:
    """The sim driver set on the real monotonic clock; ``reach_seed``: the person's hand moves along
    a random reach toward ``hand_world`` (:func:`.person.random_reach`, seeded) instead of appearing there."""
    arm = SimArm(q0)
    gripper = SimGripper(speed_m_s=gripper_speed_m_s, miss_grasps=miss_grasps)
    hand = None if hand_world is None else np.asarray(hand_world, dtype=np.float64)
    reach = (None if reach_seed is None or hand is None else  # the person stands beyond the hand, seen from the base
             random_reach(np.random.default_rng(reach_seed), hand, person_axis=(float(hand[0]), float(hand[1]), 0.0)))
    person = ScriptedPerson(arm, gripper, hand, appear_after_s=appear_after_s, pull_after_s=pull_after_s,
                            reach=reach, seed=reach_seed or 0)
    return Drivers("sim", arm, gripper, SceneCamera(scene), person)
