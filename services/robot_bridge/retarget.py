"""Re-targeting while presenting: the handover pose follows the person's hand.

Every ``period_s`` (10 Hz by default) :meth:`Retargeter.step` takes the hand (:mod:`.hand`) and the
arm's state and decides:

1. the presentation pose for the hand now (:func:`presentation_pose`): the person's part (the
   human area) at the palm, turned to face it (the smallest turn of the planned handover
   orientation; only
   about the vertical when the object must stay upright); before the hand is first seen, the
   planned handover pose ``default_goal`` (so the arm turns to the person meanwhile);
2. it must lie in the planner's permitted workspace (:class:`shared.wire.bridge.ServoPermit`) and
   have an IK solution from the current joints (else turned about the vertical by up to
   ``facing_yaws_deg``, facing the palm less), else the arm **pauses** (holds at rest) and waits;
3. the goal of this step is that pose, or a step of at most ``max_step_m`` / ``max_step_deg``
   toward it (so that a joint-space segment stays close to the straight Cartesian line);
4. IK of the step's goal from the current joints, and a short segment from the current state to
   rest there (:func:`.servo.rest_segment`: velocity-, acceleration- and jerk-bounded);
5. the segment's poses must keep the object-state constraints (:mod:`shared.object_state`), or
   improve a violated one, else the arm pauses;
6. the segment goes to the gate like every trajectory (the caller submits it).

A hand that moves less than the dead band gives no new segment (the arm comes to rest, so the
person can take the object). A hand unseen for ``hand_timeout_s`` holds the arm still; unseen for
``retreat_after_s`` more, the arm retreats to where the presentation began and the step reports
``gave_up``. ``one_shot`` computes the pose once, at the first sight of the hand (today's
presentation, for comparison).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.robot_bridge.hand import HandObservation
from services.robot_bridge.kinematics import panda_ik, panda_tcp_pose, rotation_error
from services.robot_bridge.safety import PANDA_LIMITS, JointLimits
from services.robot_bridge.servo import ServoBounds, acceleration_bound, rest_segment
from shared.geometry import axis_angle, rotation_between
from shared.object_state import margin_deg, worst_margin_deg
from shared.robot import PANDA_JOINT_NAMES, PANDA_MAX_REACH_M, PANDA_SHOULDER_M
from shared.wire.bridge import HeldObject, PoseConstraint, ServoPermit
from shared.wire.common import JointTrajectory

#: An IK left this far from the point (m) has no turn worth trying: the point is out of reach.
FAR_FROM_REACH_M = 0.08

Action = Literal["wait", "move", "hold", "pause", "lost", "retreat", "gave_up"]


@dataclass(frozen=True)
class RetargetConfig:
    """Rates, steps, dead band and timeouts of re-targeting (m, deg, s)."""

    period_s: float = 0.1
    max_step_m: float = 0.08
    max_step_deg: float = 25.0
    deadband_m: float = 0.012
    deadband_deg: float = 4.0
    standoff_m: float = 0.0
    hand_timeout_s: float = 0.5
    retreat_after_s: float = 2.0
    find_timeout_s: float = 10.0
    segment_valid_s: float = 2.0
    one_shot: bool = False
    #: Turns (deg) about the vertical tried, in order from the last one that worked, when the arm
    #: cannot face the palm exactly: the human area stays at the palm, facing it less.
    facing_yaws_deg: tuple[float, ...] = (0.0, 20.0, -20.0, 40.0, -40.0, 60.0, -60.0)
    bounds: ServoBounds = field(default_factory=ServoBounds)


@dataclass(frozen=True)
class Decision:
    """What one step decided: ``action``, why, and the segment to submit (``move``/``retreat``)."""

    action: Action
    reason: str = ""
    trajectory: JointTrajectory | None = None
    goal: np.ndarray | None = None


def presented_point_grip(held: HeldObject) -> tuple[np.ndarray, np.ndarray]:
    """The point of the object presented to the palm and the facing direction, gripper frame (3,):
    the human area's centre and the direction to it from the object's centre; with no human area,
    the object's centre and the direction from the grasp to it (the end away from the gripper)."""
    c = np.asarray(held.centre_grip, dtype=np.float64)
    if held.human_area_grip is not None:
        h = np.asarray(held.human_area_grip, dtype=np.float64)
        if np.linalg.norm(h - c) > 1e-3:
            return h, (h - c) / np.linalg.norm(h - c)
    return c, c / max(float(np.linalg.norm(c)), 1e-9)


def _horizontal(v: np.ndarray) -> np.ndarray:
    return np.array([v[0], v[1], 0.0])


def presentation_pose(T_now: np.ndarray, held: HeldObject, hand_world: np.ndarray, palm_normal: np.ndarray | None,
                      constraints: list[PoseConstraint], standoff_m: float = 0.0) -> np.ndarray:
    """The gripper pose (4, 4) that puts the presented point at the palm ``hand_world`` (3,) (back
    ``standoff_m`` toward the object) facing it: the facing direction turned onto the direction to
    the palm (``-palm_normal``, else level from the robot's base to the hand) by the smallest turn
    of the current orientation ``T_now`` (4, 4), or, when an ``upright`` constraint holds, by a turn
    about the vertical only (which keeps the tilt)."""
    p_grip, u_grip = presented_point_grip(held)
    R = np.asarray(T_now, dtype=np.float64)[:3, :3]
    hand = np.asarray(hand_world, dtype=np.float64)
    d = -np.asarray(palm_normal, dtype=np.float64) if palm_normal is not None else _horizontal(hand)
    if np.linalg.norm(d) < 1e-6:
        d = np.array([1.0, 0.0, 0.0])
    d = d / np.linalg.norm(d)
    u = R @ u_grip
    if any(c.kind == "upright" for c in constraints):
        a, b = _horizontal(u), _horizontal(d)
        if np.linalg.norm(a) > 1e-6 and np.linalg.norm(b) > 1e-6:
            angle = float(np.arctan2(np.cross(a, b)[2], a @ b))
            R_goal = axis_angle(np.array([0.0, 0.0, 1.0]), angle) @ R
        else:
            R_goal = R
    else:
        R_goal = rotation_between(u, d) @ R
    T = np.eye(4)
    T[:3, :3] = R_goal
    T[:3, 3] = hand - standoff_m * d - R_goal @ p_grip
    return T


def step_toward(T_now: np.ndarray, T_goal: np.ndarray, max_step_m: float, max_step_deg: float) -> np.ndarray:
    """``T_goal`` (4, 4), or the pose at most ``max_step_m`` and ``max_step_deg`` from ``T_now`` toward it."""
    dp = T_goal[:3, 3] - T_now[:3, 3]
    rv = rotation_error(T_goal[:3, :3], T_now[:3, :3])
    dist, angle = float(np.linalg.norm(dp)), float(np.degrees(np.linalg.norm(rv)))
    frac = min(1.0, max_step_m / dist if dist > 0 else 1.0, max_step_deg / angle if angle > 0 else 1.0)
    if frac >= 1.0:
        return np.array(T_goal, dtype=np.float64)
    T = np.eye(4)
    T[:3, 3] = T_now[:3, 3] + frac * dp
    T[:3, :3] = axis_angle(rv, frac * np.linalg.norm(rv)) @ T_now[:3, :3] if angle > 0 else T_now[:3, :3]
    return T


def in_permit(T: np.ndarray, permit: ServoPermit) -> str:
    """``""`` if the TCP of ``T`` (4, 4) lies in the permit's workspace, else why not."""
    p = np.asarray(T)[:3, 3]
    off = float(np.linalg.norm(p - permit.centre_world))
    if off > permit.radius_m:
        return f"{off:.2f} m from the permitted centre (at most {permit.radius_m:g})"
    if p[2] < permit.z_min_m:
        return f"{p[2]:.2f} m high (at least {permit.z_min_m:g})"
    return ""


def _pose_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])),
            float(np.degrees(np.linalg.norm(rotation_error(A[:3, :3], B[:3, :3])))))


class Retargeter:
    """Decides each step of a presentation that follows the hand (see the module docstring).
    ``q_home`` (7,): where the presentation began (the end of the turn to the person), the retreat's
    goal; ``default_goal`` (4, 4): the planned handover pose, aimed at until the hand is seen.
    Clock: the driver's (s), given to :meth:`step`."""

    def __init__(self, held: HeldObject, constraints: list[PoseConstraint], permit: ServoPermit, q_home: np.ndarray,
                 config: RetargetConfig = RetargetConfig(), limits: JointLimits = PANDA_LIMITS,
                 start_s: float = 0.0, default_goal: np.ndarray | None = None) -> None:
        self.default_goal = None if default_goal is None else np.asarray(default_goal, dtype=np.float64)
        self.held, self.constraints, self.permit, self.config, self.limits = held, constraints, permit, config, limits
        self.q_home = np.asarray(q_home, dtype=np.float64)
        #: The orientation presentations turn from (the planned handover pose, else where it began), so
        #: a goal depends on the hand only, not on where the arm is on its way (no drift in roll).
        self._T_ref = panda_tcp_pose(self.q_home) if self.default_goal is None else self.default_goal
        self._start_s = start_s
        self._last_step_s = -np.inf
        self._goal: np.ndarray | None = None  # the presentation pose last aimed at
        self._final = False  # the last segment went to the presentation pose itself, not a step toward it
        self._fixed: np.ndarray | None = None  # one-shot: the pose computed once
        self._q_reach: np.ndarray | None = None  # the IK solution of the last goal aimed at
        self._yaw = 0.0  # the turn from facing the palm that the last goal needed
        self._unreachable: tuple[np.ndarray, str] | None = None  # the last goal out of reach, and why
        self._seen = False
        self._lost_since: float | None = None
        self._retreating = False
        self.steps = 0

    def due(self, now_s: float) -> bool:
        return now_s - self._last_step_s >= self.config.period_s - 1e-9

    def step(self, now_s: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, hand: HandObservation | None,
             moving: bool) -> Decision:
        """One decision at ``now_s`` from the joints ``q``, ``qd``, ``qdd`` (7,) and the hand."""
        cfg = self.config
        self._last_step_s = now_s
        self.steps += 1
        if self._retreating:
            return Decision("retreat" if moving else "gave_up", "the hand was lost: retreated")
        fresh = hand is not None and hand.age_s <= cfg.hand_timeout_s
        if cfg.one_shot and self._fixed is not None:
            fresh = True
        elif not fresh:
            if not self._seen:
                if now_s - self._start_s > cfg.find_timeout_s:
                    return Decision("gave_up", f"no hand seen in {cfg.find_timeout_s:g} s")
                if self.default_goal is None:
                    return Decision("wait", "looking for the hand")
                return self._aim(q, qd, qdd, panda_tcp_pose(q), self.default_goal, None, "turning to the person")
            self._lost_since = now_s if self._lost_since is None else self._lost_since
            if now_s - self._lost_since <= cfg.retreat_after_s:
                return Decision("lost", f"hand lost for {now_s - self._lost_since:.1f} s: holding still")
            return self._retreat(q, qd, qdd)
        self._seen, self._lost_since = True, None
        T_now = panda_tcp_pose(q)
        if cfg.one_shot:
            if self._fixed is None:
                assert hand is not None
                self._fixed = presentation_pose(self._T_ref, self.held, hand.position_world, hand.palm_normal,
                                                self.constraints, cfg.standoff_m)
            goal, person = self._fixed, None if hand is None else hand.position_world
        else:
            assert hand is not None
            goal = presentation_pose(self._T_ref, self.held, hand.position_world, hand.palm_normal, self.constraints,
                                     cfg.standoff_m)
            person = hand.position_world
            if hand.palm_normal is not None:  # facing the palm level is the fallback of facing it exactly
                level = presentation_pose(self._T_ref, self.held, hand.position_world, None, self.constraints,
                                          cfg.standoff_m)
                return self._aim(q, qd, qdd, T_now, goal, person, "following the hand", (level,))
        return self._aim(q, qd, qdd, T_now, goal, person, "following the hand")

    def _aim(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, T_now: np.ndarray, goal: np.ndarray,
             person: np.ndarray | None, doing: str, fallbacks: tuple[np.ndarray, ...] = ()) -> Decision:
        """A segment toward the presentation pose ``goal`` (4, 4) (or one of ``fallbacks`` when it is
        out of reach), or why the arm holds or pauses."""
        cfg = self.config
        outside = in_permit(goal, self.permit)
        if outside:
            return Decision("pause", f"outside the permitted workspace: {outside}", goal=goal)
        if self._goal is not None and self._final:
            dist, angle = _pose_distance(goal, self._goal)
            if dist <= cfg.deadband_m and angle <= cfg.deadband_deg:
                return Decision("hold", "at the hand" if person is not None else "at the handover pose",
                                goal=self._goal)
        too_far = float(np.linalg.norm(goal[:3, 3] - PANDA_SHOULDER_M)) - PANDA_MAX_REACH_M
        if too_far > 0:
            return Decision("pause", f"out of reach ({too_far * 100:.0f} cm beyond the arm's reach)", goal=goal)
        if self._unreachable is not None:  # the same goal as the last one out of reach: no new IK
            dist, angle = _pose_distance(goal, self._unreachable[0])
            if dist <= cfg.deadband_m and angle <= cfg.deadband_deg:
                return Decision("pause", self._unreachable[1], goal=goal)
        found: tuple[np.ndarray, np.ndarray, float] | str = ""
        for candidate in (goal, *fallbacks):
            found = self._reachable(candidate, q)
            if not isinstance(found, str):
                break
        if isinstance(found, str):
            self._unreachable = (goal, found)
            return Decision("pause", found, goal=goal)
        self._unreachable = None
        q_reach, reachable, yaw = found
        T_step = step_toward(T_now, reachable, cfg.max_step_m, cfg.max_step_deg)
        final = _pose_distance(T_step, reachable)[0] < 1e-9 and _pose_distance(T_step, reachable)[1] < 1e-6
        q_goal = q_reach if final else panda_ik(T_step, q, limits=self.limits).q
        traj, why = self.segment_to(q, qd, qdd, q_goal, person)
        if traj is None:
            return Decision("pause", why, goal=goal)
        self._goal, self._final, self._q_reach, self._yaw = goal, final, q_reach, yaw
        return Decision("move", doing + (f" (turned {yaw:+.0f} deg from facing it: the arm cannot face it)"
                                         if yaw else ""), traj, reachable)

    def _reachable(self, goal: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | str:
        """IK for ``goal`` (4, 4), else for it turned about the vertical through the presented point by
        the next of ``facing_yaws_deg`` (the point stays at the palm, an upright object stays upright;
        the last turn that worked is tried first): ``(q, pose, yaw_deg)``, or why none is reachable.
        Warm-started from the last solution (the hand moves little between steps)."""
        p_grip, _ = presented_point_grip(self.held)
        point = goal[:3, :3] @ p_grip + goal[:3, 3]
        last = None
        for k, yaw in enumerate(sorted(self.config.facing_yaws_deg, key=lambda a: abs(a - self._yaw))):
            T = np.array(goal, dtype=np.float64)
            if yaw:
                T[:3, :3] = axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(yaw)) @ goal[:3, :3]
                T[:3, 3] = point - T[:3, :3] @ p_grip
            if in_permit(T, self.permit):
                continue
            for seed in ([q] if self._q_reach is None else [self._q_reach, q])[: 2 if k == 0 else 1]:
                last = panda_ik(T, seed, limits=self.limits, max_iterations=150 if k == 0 else 40)
                if last.success:
                    return last.q, T, float(yaw)
            if last is not None and last.position_error_m > FAR_FROM_REACH_M:
                break  # the point itself is out of reach: no turn brings it back
        if last is None:
            return "out of reach: no turn of the presentation lies in the permitted workspace"
        return (f"out of reach ({last.position_error_m * 100:.1f} cm, {last.rotation_error_deg:.0f} deg left at "
                "the last turn tried)")

    def _retreat(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Decision:
        traj, why = self.segment_to(q, qd, qdd, self.q_home)
        if traj is None:
            return Decision("lost", f"hand lost; retreat not possible yet: {why}")
        self._retreating = True
        return Decision("retreat", "hand lost: retreating to where the presentation began", traj)

    def segment_to(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, q_goal: np.ndarray,
                   person: np.ndarray | None = None, *, constrained: bool = True) -> tuple[JointTrajectory | None, str]:
        """A servo segment from the state ``q, qd, qdd`` (7,) to rest at ``q_goal`` (7,) that keeps (or
        improves) the constraints (with ``person`` (3,) for ``point_away``), or ``None`` and why not."""
        bounds = self.config.bounds
        amax = acceleration_bound(bounds, self.limits)
        seg = rest_segment(q, qd, np.clip(qdd, -amax, amax), q_goal, bounds, self.limits)
        if seg is None:
            return None, "the arm moves faster than a servo segment may start"
        t, qs, qds, qdds = seg
        margin = 1e-3  # the quintic may overshoot its goal when it starts moving: never past a limit
        if ((qs < self.limits.q_min + margin) | (qs > self.limits.q_max - margin)).any():
            return None, "the segment would run into a joint limit"
        if constrained and self.constraints:
            poses = [panda_tcp_pose(x) for x in qs[::2]] + [panda_tcp_pose(qs[-1])]
            worst, which = worst_margin_deg(poses, self.constraints, self.held, person)
            if worst < 0:
                start = min(margin_deg(poses[0], c, self.held, person) for c in self.constraints)
                end = min(margin_deg(poses[-1], c, self.held, person) for c in self.constraints)
                if end <= start:
                    return None, f"the segment would break the {which} constraint by {-worst:.1f} deg"
        return JointTrajectory(plan_id=self.permit.plan_id, joint_names=list(PANDA_JOINT_NAMES), t_s=t, q=qs, qd=qds,
                               qdd=qdds, valid_until_ns=time.time_ns() + int(self.config.segment_valid_s * 1e9),
                               label="follow hand"), ""
