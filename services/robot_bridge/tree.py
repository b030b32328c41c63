"""The handover as a py_trees behaviour tree (paper Sec. 4.5, Fig. 4).

::

    handover (selector)
      main (sequence, under the handover deadline)
        receive command
        pick (retry: re-plan)      capture frame -> request plan (retry) -> open -> approach -> grasp -> close
        lift -> check holding
        turn to the person         the plan's to_person trajectory
        present                    with the planner's servo permit: follow the hand until the pull
                                   (:mod:`.present`) -> release -> retreat; else once:
          find hand (retry)          detect hand (timeout)
          plan presentation (retry)  the pose aligned with the hand, and the retreat
          present -> wait for pull (timeout) -> release -> retreat
        done
      safe abort                   stop, hold position, keep the object, report why

Failures: plan requests are retried with a back-off unless the plan source says retrying cannot
help (``retryable=False``); a missed grasp re-plans from a fresh frame; a motion stopped by an
offboard outage (or stale commands), or expired before it could start, pauses until the services
are back and resumes with the rest planned from where the arm stands; hand detection and the
person's pull have timeouts; whatever still fails ends in the safe abort.

Nodes never block: asynchronous work (the plan source, the camera) runs as asyncio tasks the nodes
poll. Every status change of a node is published as an event. The planning step depends only on
:class:`PlanSource`, so tests and the pipeline client can stand behind it.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Coroutine
from enum import Enum, auto
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from services.robot_bridge.context import (
    NOT_TASK_COMPLIANT,
    HandoverContext,
    PlanFailed,
    Provenance,
    Step,
    describe_error,
)
from services.robot_bridge.context import HandoverCommand as HandoverCommand
from services.robot_bridge.context import PlanSource as PlanSource
from services.robot_bridge.context import TreeConfig as TreeConfig
from services.robot_bridge.events import EventLog
from services.robot_bridge.keep_state import KeepsObjectState
from services.robot_bridge.present import presentation
from services.robot_bridge.safety import GateCode
from shared.messages import ErrorCode
from shared.wire.bridge import HandoverMotion, HandoverPlan, PlannedMotion, PlanRequest
from shared.wire.common import JointTrajectory

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------------
# nodes
# --------------------------------------------------------------------------------------------------


class AsyncStep(Step):
    """A node that runs :meth:`run` as an asyncio task (cancelled when the node is interrupted)."""

    timeout_s: float | None = None

    def __init__(self, name: str, ctx: HandoverContext) -> None:
        super().__init__(name, ctx)
        self._task: asyncio.Task[None] | None = None

    def run(self) -> Coroutine[Any, Any, None]:
        raise NotImplementedError

    def initialise(self) -> None:
        self._task = asyncio.get_running_loop().create_task(asyncio.wait_for(self.run(), self.timeout_s))

    def update(self) -> Status:
        assert self._task is not None
        if not self._task.done():
            return Status.RUNNING
        exc = self._task.exception()
        if exc is None:
            return Status.SUCCESS
        if getattr(exc, "retryable", True) is False:
            self.ctx.fatal = f"{self.name}: {describe_error(exc)}"
        return self.fail(describe_error(exc))

    def terminate(self, new_status: Status) -> None:
        if self._task is not None and not self._task.done():
            self._task.cancel()


async def services_back(ctx: HandoverContext) -> None:
    """Wait while watched offboard services are gone (at most ``outage_timeout_s``)."""
    deadline = time.monotonic() + ctx.config.outage_timeout_s
    while ctx.motion.watch.gone:
        if time.monotonic() > deadline:
            raise PlanFailed(ErrorCode.UNAVAILABLE, f"offboard services gone: {', '.join(ctx.motion.watch.gone)}")
        await asyncio.sleep(ctx.config.tick_period_s)


class ReceiveCommand(Step):
    """The command is in: say what is asked."""

    def update(self) -> Status:
        cmd = self.ctx.command
        self.feedback_message = f"{cmd.object_name}: {cmd.task}"
        return Status.SUCCESS


class CaptureFrame(AsyncStep):
    """The command's frame, or a fresh one from the camera (again at every re-plan)."""

    timeout_s = 10.0

    async def run(self) -> None:
        cmd = self.ctx.command
        try:
            self.ctx.frame = cmd.frame or await asyncio.to_thread(self.ctx.drivers.camera.capture, cmd.scene)
        except (OSError, ValueError) as exc:  # no such scene, not a scene file: asking again cannot help
            raise PlanFailed("NO_FRAME", str(exc), retryable=False) from exc


class RequestPlan(AsyncStep):
    """Ask the plan source for grasp, handover pose and trajectories (backing off before retries).
    A plan that is not task compliant (its grasp closes on the person's part) is refused, final,
    unless the command allows a compromise; then the node says which part the robot holds."""

    def update(self) -> Status:
        status = super().update()
        plan = self.ctx.plan
        if status == Status.SUCCESS and plan is not None and not plan.task_compliant:
            self.feedback_message = (f"no grasp leaves your part free: the robot holds the {plan.robot_holds} "
                                     "(compromise allowed)")
        return status

    async def run(self) -> None:
        ctx = self.ctx
        if ctx.plan_requests:
            await asyncio.sleep(ctx.config.plan_backoff_s)
        await services_back(ctx)
        ctx.plan_requests += 1
        assert ctx.frame is not None
        request = PlanRequest(handover_id=ctx.command.handover_id, frame=ctx.frame,
                              object_name=ctx.command.object_name, task=ctx.command.task,
                              q_start=ctx.drivers.arm.state().q,
                              person_position_world=ctx.command.person_position_world,
                              allow_compromise=ctx.command.allow_compromise)
        plan = await asyncio.wait_for(ctx.source.plan(request), ctx.config.plan_timeout_s)
        if not plan.task_compliant and not ctx.command.allow_compromise:
            raise PlanFailed(NOT_TASK_COMPLIANT, f"no grasp leaves the person's part free (the robot would hold "
                             f"the {plan.robot_holds or 'part the person holds'}); allow a compromise to hand it "
                             "over anyway", retryable=False)
        ctx.plan = plan


class PlanPresentation(AsyncStep):
    """Ask the plan source for the presentation aligned with the detected hand, and the retreat."""

    async def run(self) -> None:
        ctx = self.ctx
        assert ctx.plan is not None and ctx.hand_world is not None
        await services_back(ctx)
        ctx.presentation = await asyncio.wait_for(
            ctx.source.plan_handover(ctx.plan, ctx.drivers.arm.state().q, ctx.hand_world), ctx.config.plan_timeout_s)


class MoveGripper(Step):
    """Open to a width, or grasp an object of that width (then the gripper must hold it)."""

    def __init__(self, name: str, ctx: HandoverContext, width_m: Callable[[HandoverContext], float],
                 grasp: bool = False) -> None:
        super().__init__(name, ctx)
        self.width_m = width_m
        self.grasp = grasp

    def initialise(self) -> None:
        gripper = self.ctx.drivers.gripper
        width = min(self.width_m(self.ctx), gripper.max_width_m)
        (gripper.grasp if self.grasp else gripper.move)(width)

    def update(self) -> Status:
        state = self.ctx.drivers.gripper.state()
        if state.moving:
            return Status.RUNNING
        if self.grasp and not state.holding:
            return self.fail(f"closed on nothing (width {state.width_m * 1000:.1f} mm)")
        return Status.SUCCESS


class ExecuteMode(Enum):
    """Where an :class:`Execute` node stands: its trajectory running, paused until the offboard
    services are back, or the rest of it being planned."""

    MOVING = auto()
    PAUSED = auto()
    RESUMING = auto()


class Execute(Step):
    """Execute one trajectory through the motion controller.

    When an offboard outage or stale commands stop it, or it expired before it could start, the node
    pauses until the watched services are back (at most ``outage_timeout_s``) and resumes with the
    rest planned by the plan source from where the arm stands (at most ``resume_attempts`` times).
    Any other refusal by the gate fails the node.
    """

    RESUMABLE = frozenset({GateCode.OUTAGE, GateCode.EXPIRED})

    def __init__(self, name: str, ctx: HandoverContext,
                 select: Callable[[HandoverContext], tuple[JointTrajectory, Provenance]]) -> None:
        super().__init__(name, ctx)
        self.select = select
        self._goal: JointTrajectory | None = None
        self._mode = ExecuteMode.MOVING
        self._failure = ""
        self._resumes = 0
        self._paused_at = 0.0
        self._task: asyncio.Task[PlannedMotion] | None = None

    def initialise(self) -> None:
        traj, origin = self.select(self.ctx)
        self._goal, self._failure, self._resumes, self._task = traj, "", 0, None
        self._start(traj, origin.key, origin.source)

    def _start(self, traj: JointTrajectory, key: str, source: str) -> None:
        verdict = self.ctx.motion.submit(traj, key=key, source=source, commander=self.ctx.commander)
        if verdict.ok:
            self._mode = ExecuteMode.MOVING
        elif verdict.code in self.RESUMABLE:
            self._pause(f"refused, {verdict.code}: {verdict.reason}")
        else:
            self._failure = f"refused, {verdict.code}: {verdict.reason}"

    def _pause(self, why: str) -> None:
        if self._resumes >= self.ctx.config.resume_attempts:
            self._failure = f"{why} ({self._resumes} resumes spent)"
            return
        self._mode, self._paused_at = ExecuteMode.PAUSED, time.monotonic()
        self.feedback_message = f"paused: {why}"
        self.ctx.events.emit("motion", why, node=self.name, status="paused")

    def update(self) -> Status:
        ctx = self.ctx
        if self._mode is ExecuteMode.MOVING and not self._failure:
            ctx.motion.feed(ctx.commander)
            state = ctx.motion.supervise_once()
            if state.motion == "moving":
                return Status.RUNNING
            if state.motion == "finished":
                return Status.SUCCESS
            self._pause(f"stopped: {state.stop_reason or state.motion}")
        elif self._mode is ExecuteMode.PAUSED:
            if ctx.motion.watch.gone:
                if time.monotonic() - self._paused_at > ctx.config.outage_timeout_s:
                    self._failure = f"offboard services still gone: {', '.join(ctx.motion.watch.gone)}"
            else:
                assert self._goal is not None
                self._resumes += 1
                self._mode = ExecuteMode.RESUMING
                self._task = asyncio.get_running_loop().create_task(asyncio.wait_for(
                    ctx.source.plan_motion(ctx.drivers.arm.state().q, self._goal.q[-1], self._goal.label),
                    ctx.config.plan_timeout_s))
                self.feedback_message = f"resuming ({self._resumes})"
                ctx.events.emit("motion", f"planning the rest of {self._goal.label or self.name}", node=self.name,
                                status="resuming")
        elif self._mode is ExecuteMode.RESUMING:
            assert self._task is not None
            if self._task.done():
                exc = self._task.exception()
                if exc is not None:
                    self._pause(f"resume not planned, {describe_error(exc)}")
                else:
                    rest = self._task.result()
                    self._start(rest.trajectory, rest.key, rest.source)
        return self.fail(self._failure) if self._failure else Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status != Status.INVALID:
            return
        if self._task is not None and not self._task.done():
            self._task.cancel()
        if self._mode is ExecuteMode.MOVING:
            self.ctx.motion.stop(f"{self.name} interrupted")


class CheckHolding(Step):
    """The object is still in the gripper."""

    def update(self) -> Status:
        return Status.SUCCESS if self.ctx.drivers.gripper.state().holding else self.fail("the object is lost")


class DetectHand(Step):
    """Look for the person's hand until it is seen (single-shot detections, one per tick)."""

    def update(self) -> Status:
        hand = self.ctx.drivers.person.hand_position()
        if hand is None:
            self.feedback_message = "looking for the hand"
            return Status.RUNNING
        self.ctx.hand_world = np.asarray(hand, dtype=np.float64)
        self.feedback_message = f"hand at {np.round(self.ctx.hand_world, 3).tolist()}"
        return Status.SUCCESS


class WaitForPull(Step):
    """Hold still until the person pulls the object."""

    def update(self) -> Status:
        if not self.ctx.drivers.gripper.state().holding:
            return self.fail("the object is lost")
        if self.ctx.drivers.person.pulling():
            self.feedback_message = "the person pulls"
            return Status.SUCCESS
        self.feedback_message = "waiting for the person to take the object"
        return Status.RUNNING


class Finish(Step):
    def update(self) -> Status:
        self.ctx.outcome = "succeeded"
        return Status.SUCCESS


class SafeAbort(Step):
    """Stop, hold position, keep whatever is held (never drop an object), record why."""

    def update(self) -> Status:
        reason = first_failure(self.parent) if self.parent is not None else ""
        reason = reason or "handover failed"
        self.ctx.motion.stop(f"abort: {reason}")
        self.ctx.outcome, self.ctx.reason = "aborted", reason
        self.feedback_message = f"stopped safely: {reason}"
        return Status.SUCCESS


class RetryUnlessFatal(py_trees.decorators.Retry):
    """py_trees' Retry, except that a failure marked fatal in the context is final at once."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, num_failures: int,
                 ctx: HandoverContext) -> None:
        super().__init__(name, child, num_failures)
        self.ctx = ctx

    def update(self) -> Status:
        if self.decorated.status == Status.FAILURE and self.ctx.fatal:
            self.feedback_message = f"not retried: {self.ctx.fatal}"
            return Status.FAILURE
        return super().update()


def _plan(ctx: HandoverContext) -> HandoverPlan:
    assert ctx.plan is not None
    return ctx.plan


def _presentation(ctx: HandoverContext) -> HandoverMotion:
    assert ctx.presentation is not None
    return ctx.presentation


def build_tree(ctx: HandoverContext) -> py_trees.behaviour.Behaviour:
    """The handover tree of the module docstring, bound to ``ctx``."""
    cfg = ctx.config
    Sequence, Timeout = py_trees.composites.Sequence, py_trees.decorators.Timeout

    def retry(name: str, child: py_trees.behaviour.Behaviour, attempts: int) -> py_trees.behaviour.Behaviour:
        return RetryUnlessFatal(name, child, attempts, ctx)

    def gripper(name: str, width: Callable[[HandoverContext], float],
                grasp: bool = False) -> py_trees.behaviour.Behaviour:
        return Timeout(f"{name} (timeout)", MoveGripper(name, ctx, width, grasp), cfg.gripper_timeout_s)

    pick = Sequence("pick", memory=True, children=[
        CaptureFrame("capture frame", ctx),
        retry("plan (retry)", RequestPlan("request plan", ctx), cfg.plan_attempts),
        gripper("open", lambda c: _plan(c).width_m + cfg.pregrasp_margin_m),
        Execute("approach", ctx, lambda c: (_plan(c).approach, _plan(c))),
        Execute("grasp", ctx, lambda c: (_plan(c).grasp, _plan(c))),
        gripper("close", lambda c: _plan(c).width_m, grasp=True),
    ])
    main = Sequence("main", memory=True, children=[
        ReceiveCommand("receive command", ctx),
        retry("pick (re-plan)", pick, cfg.grasp_attempts),
        KeepsObjectState("lift keeps the object's state", ctx, lambda c: _plan(c).lift),
        Execute("lift", ctx, lambda c: (_plan(c).lift, _plan(c))),
        CheckHolding("check holding", ctx),
        KeepsObjectState("turn keeps the object's state", ctx, lambda c: _plan(c).to_person),
        Execute("turn to the person", ctx, lambda c: (_plan(c).to_person, _plan(c))),
        presentation(ctx, once=[
            retry("find hand", Timeout("detect hand", DetectHand("look for hand", ctx), cfg.hand_timeout_s),
                  cfg.hand_attempts),
            retry("plan presentation (retry)", PlanPresentation("plan presentation", ctx), cfg.plan_attempts),
            KeepsObjectState("presentation keeps the object's state", ctx, lambda c: _presentation(c).present),
            Execute("present", ctx, lambda c: (_presentation(c).present, _presentation(c))),
            Timeout("wait for pull", WaitForPull("hold for the person", ctx), cfg.release_timeout_s),
            gripper("release", lambda c: c.drivers.gripper.max_width_m),
            Execute("retreat", ctx, lambda c: (_presentation(c).retreat, _presentation(c))),
        ], release=lambda: gripper("release", lambda c: c.drivers.gripper.max_width_m)),
        Finish("done", ctx),
    ])
    return py_trees.composites.Selector("handover", memory=True, children=[
        Timeout("handover deadline", main, cfg.handover_timeout_s),
        SafeAbort("safe abort", ctx),
    ])


def first_failure(root: py_trees.behaviour.Behaviour) -> str:
    """``node: why`` of the deepest failed node under ``root`` (children come before parents); a
    condition (``is_condition``) that fails only chooses a branch and is not a failure."""
    for node in root.iterate():
        if node.status == Status.FAILURE and not getattr(node, "is_condition", False):
            return f"{node.name}: {node.feedback_message}"
    return ""


class TransitionReporter(py_trees.visitors.VisitorBase):
    """After each tick, publishes every node whose status changed as a ``node`` event (resets to
    INVALID are tracked, not published)."""

    def __init__(self, events: EventLog) -> None:
        super().__init__(full=True)
        self.events = events
        self._last: dict[Any, Status] = {}

    def run(self, behaviour: py_trees.behaviour.Behaviour) -> None:
        if self._last.get(behaviour.id) == behaviour.status:
            return
        self._last[behaviour.id] = behaviour.status
        if behaviour.status != Status.INVALID:
            self.events.emit("node", behaviour.feedback_message, node=behaviour.name, status=behaviour.status.value)


def deepest_running(root: py_trees.behaviour.Behaviour) -> str:
    """The name of the innermost running node (the phase shown by ``status``)."""
    tip = root.tip()
    return tip.name if tip is not None and tip.status == Status.RUNNING else ""


class HandoverRun:
    """One handover: the tree, ticked until it ends; cancelling it stops the arm."""

    def __init__(self, ctx: HandoverContext) -> None:
        self.ctx = ctx
        self.root = build_tree(ctx)
        self.tree = py_trees.trees.BehaviourTree(self.root)
        self.tree.add_visitor(TransitionReporter(ctx.events))

    @property
    def phase(self) -> str:
        return deepest_running(self.root)

    async def run(self) -> str:
        """Tick until the tree ends; returns the outcome (``succeeded`` or ``aborted``)."""
        ctx = self.ctx
        t0 = time.monotonic()
        try:
            while True:
                self.tree.tick()
                if self.root.status != Status.RUNNING:
                    break
                await asyncio.sleep(ctx.config.tick_period_s)
        finally:
            if self.root.status == Status.RUNNING:  # cancelled from outside
                self.root.stop(Status.INVALID)
                ctx.motion.stop("handover cancelled")
                ctx.outcome, ctx.reason = "aborted", "cancelled"
        log.info("handover %s %s in %.2f s %s", ctx.command.handover_id, ctx.outcome, time.monotonic() - t0,
                 ctx.reason)
        return ctx.outcome
