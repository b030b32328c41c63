"""The presentation branch of the handover tree: follow the hand when the planner permits it,
else present once as planned.

::

    present (sequence)
      follow the hand (selector)     succeeds at once without a servo permit
        no servo permit?
        follow (sequence)            follow hand (re-targeting until the pull; at most the tree's hand
                                     and release timeouts together) -> release -> retreat
      present once (selector)        succeeds at once when the hand was followed
        hand followed?
        once (sequence)              the nodes the tree had: find hand -> plan -> present -> pull -> release -> retreat

A failure while following (the hand lost and the arm retreated, a gate refusal) fails the branch
and the handover (the safe abort keeps the object); it does not fall back to presenting once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import py_trees
from py_trees.common import Status

from services.robot_bridge.context import HandoverContext, Step
from services.robot_bridge.drivers.base import ArmState
from services.robot_bridge.hand import HandObservation, HandTracker
from services.robot_bridge.interpolation import cubic_hermite
from services.robot_bridge.retarget import Action, RetargetConfig, Retargeter
from services.robot_bridge.safety import Verdict
from shared.wire.common import JointTrajectory


class Check(Step):
    """A condition on the context: SUCCESS when ``test`` holds, else FAILURE (no motion)."""

    is_condition = True

    def __init__(self, name: str, ctx: HandoverContext, test: Callable[[HandoverContext], bool]) -> None:
        super().__init__(name, ctx)
        self.test = test

    def update(self) -> Status:
        return Status.SUCCESS if self.test(self.ctx) else Status.FAILURE


def can_follow(ctx: HandoverContext) -> bool:
    """The plan carries a servo permit and where the object sits in the gripper."""
    return ctx.plan is not None and ctx.plan.servo_permit is not None and ctx.plan.held is not None


class FollowHand(Step):
    """Present following the hand (:class:`.retarget.Retargeter`) until the person pulls. Hand
    positions come from ``ctx.hands`` (the hand stream) and from the person driver."""

    def __init__(self, name: str, ctx: HandoverContext, config: RetargetConfig | None = None) -> None:
        super().__init__(name, ctx)
        self.config = config or RetargetConfig()
        self.retargeter: Retargeter | None = None
        self._failure = ""
        self._last: tuple[float, JointTrajectory] | None = None
        self._action: Action | None = None

    def initialise(self) -> None:
        ctx = self.ctx
        assert ctx.plan is not None and ctx.plan.servo_permit is not None and ctx.plan.held is not None
        self._failure, self._last, self._action = "", None, None
        if ctx.hands is None:
            ctx.hands = HandTracker()
        verdict = ctx.motion.admit_permit(ctx.plan.servo_permit, key=ctx.plan.key, plan_id=ctx.plan.plan_id)
        if not verdict.ok:
            self._failure = f"servo permit refused, {verdict.code}: {verdict.reason}"
            return
        state = ctx.drivers.arm.state()
        self.retargeter = Retargeter(ctx.plan.held, list(ctx.plan.constraints), ctx.plan.servo_permit, state.q,
                                     self.config, start_s=state.t_s)

    def _hand(self, now_s: float) -> HandObservation | None:
        assert self.ctx.hands is not None
        seen = self.ctx.drivers.person.hand_position()
        if seen is not None:
            self.ctx.hands.observe(seen, None, now_s)
        return self.ctx.hands.latest(now_s)

    def _acceleration(self, now_s: float, moving: bool) -> np.ndarray:
        if self._last is None or not moving:
            return np.zeros(7)
        t0, traj = self._last
        return cubic_hermite(traj.t_s, traj.q, traj.qd, np.array([now_s - t0]))[2][0]

    def submit(self, traj: JointTrajectory) -> Verdict:
        """Submit a servo segment, remade from the arm's state at the moment of submission."""
        ctx, retargeter = self.ctx, self.retargeter
        assert retargeter is not None and ctx.plan is not None and ctx.plan.servo_permit is not None
        started: list[tuple[float, JointTrajectory]] = []

        def rebase(state: ArmState) -> JointTrajectory | None:
            moving = state.motion == "moving"
            rebased, _ = retargeter.segment_to(state.q, state.qd, self._acceleration(state.t_s, moving),
                                               np.asarray(traj.q[-1]), constrained=False)
            started.append((state.t_s, rebased or traj))
            return rebased

        verdict = ctx.motion.submit_servo(traj, ctx.plan.servo_permit, commander=ctx.commander, rebase=rebase)
        if verdict.ok:
            self._last = started[-1]
        return verdict

    def update(self) -> Status:
        ctx = self.ctx
        if self._failure:
            return self.fail(self._failure)
        assert self.retargeter is not None and ctx.plan is not None and ctx.plan.servo_permit is not None
        ctx.motion.feed(ctx.commander)
        state = ctx.motion.supervise_once()
        if state.motion == "stopped":
            return self.fail(f"stopped: {state.stop_reason}")
        if not ctx.drivers.gripper.state().holding:
            return self.fail("the object is lost")
        hand = self._hand(state.t_s)
        if hand is not None:
            ctx.hand_world = hand.position_world
        if state.motion != "moving" and ctx.drivers.person.pulling():
            self.feedback_message = "the person pulls"
            return Status.SUCCESS
        if not self.retargeter.due(state.t_s):
            return Status.RUNNING
        moving = state.motion == "moving"
        decision = self.retargeter.step(state.t_s, state.q, state.qd, self._acceleration(state.t_s, moving), hand,
                                        moving)
        if decision.trajectory is not None:
            verdict = self.submit(decision.trajectory)
            if not verdict.ok:
                return self.fail(f"segment refused, {verdict.code}: {verdict.reason}")
        if decision.action != self._action and decision.action != "move":
            ctx.events.emit("motion", decision.reason, node=self.name, status=decision.action)
        self._action = decision.action
        self.feedback_message = decision.reason
        if decision.action == "gave_up":
            return self.fail(decision.reason)
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and self.ctx.drivers.arm.state().motion == "moving":
            self.ctx.motion.stop(f"{self.name} interrupted")


class RetreatToStart(Step):
    """After the release while following: back to where the presentation began, as one servo
    segment under the permit (the object is gone, so no constraint applies)."""

    def __init__(self, name: str, ctx: HandoverContext, follow: FollowHand) -> None:
        super().__init__(name, ctx)
        self.follow = follow
        self._started = False
        self._failure = ""

    def initialise(self) -> None:
        ctx, follow = self.ctx, self.follow
        assert follow.retargeter is not None and ctx.plan is not None and ctx.plan.servo_permit is not None
        state = ctx.drivers.arm.state()
        traj, why = follow.retargeter.segment_to(state.q, state.qd, np.zeros(7), follow.retargeter.q_home,
                                                 constrained=False)
        self._failure = why
        if traj is not None:
            verdict = follow.submit(traj)
            self._failure = "" if verdict.ok else f"refused, {verdict.code}: {verdict.reason}"

    def update(self) -> Status:
        if self._failure:
            return self.fail(self._failure)
        self.ctx.motion.feed(self.ctx.commander)
        state = self.ctx.motion.supervise_once()
        if state.motion == "moving":
            return Status.RUNNING
        return Status.SUCCESS if state.motion == "finished" else self.fail(f"stopped: {state.stop_reason}")


def presentation(ctx: HandoverContext, once: list[py_trees.behaviour.Behaviour],
                 release: Callable[[], py_trees.behaviour.Behaviour],
                 config: RetargetConfig | None = None) -> py_trees.behaviour.Behaviour:
    """The branch of the module docstring; ``once`` are the one-shot presentation's nodes (from the
    hand's detection to the retreat), ``release`` makes a gripper-release node."""
    Sequence, Selector = py_trees.composites.Sequence, py_trees.composites.Selector
    follow = FollowHand("follow hand", ctx, config)
    limit_s = ctx.config.hand_timeout_s + ctx.config.release_timeout_s  # as long as finding + waiting for the pull
    followed = Sequence("follow", memory=True, children=[
        py_trees.decorators.Timeout("follow hand (timeout)", follow, limit_s), release(),
        RetreatToStart("retreat", ctx, follow)])
    return Sequence("present", memory=True, children=[
        Selector("follow the hand", memory=True, children=[
            Check("no servo permit?", ctx, lambda c: not can_follow(c)), followed]),
        Selector("present once", memory=True, children=[
            Check("hand followed?", ctx, can_follow), Sequence("once", memory=True, children=once)]),
    ])
