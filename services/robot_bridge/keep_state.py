"""The object-state constraints on the planned legs: before the bridge executes the lift, the turn
to the person or the one-shot presentation, every ``every``-th sample's gripper pose (the bridge's
FK) must keep the plan's constraints (:mod:`shared.object_state`); a leg that breaks one fails the
handover before it moves (final: asking the planner again gives the same leg), and the safe abort
keeps the object. Re-targeting keeps them segment by segment (:mod:`.retarget`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from py_trees.common import Status

from services.robot_bridge.context import HandoverContext, Step
from services.robot_bridge.kinematics import panda_tcp_pose
from shared.errors import ErrorCode
from shared.object_state import worst_margin_deg
from shared.wire.bridge import HandoverPlan
from shared.wire.common import JointTrajectory


def leg_margin_deg(traj: JointTrajectory, plan: HandoverPlan, person_world: np.ndarray | None,
                   every: int = 5) -> tuple[float, str]:
    """The worst margin (deg) of ``plan``'s constraints over ``traj``'s samples (every ``every``-th
    and the last), and which constraint it is (``inf, ""`` without constraints or held object)."""
    if not plan.constraints or plan.held is None:
        return float("inf"), ""
    q = np.asarray(traj.q)
    poses = [panda_tcp_pose(x) for x in (*q[::every], q[-1])]
    return worst_margin_deg(poses, plan.constraints, plan.held, person_world)


class KeepsObjectState(Step):
    """Succeeds when the leg ``select`` picks keeps the plan's constraints (the person at the hand
    seen, else where the command says they stand; ``point_away`` is unchecked while neither is known)."""

    def __init__(self, name: str, ctx: HandoverContext, select: Callable[[HandoverContext], JointTrajectory]) -> None:
        super().__init__(name, ctx)
        self.select = select

    def update(self) -> Status:
        ctx = self.ctx
        assert ctx.plan is not None
        person = ctx.hand_world if ctx.hand_world is not None else ctx.command.person_position_world
        worst, which = leg_margin_deg(self.select(ctx), ctx.plan, person)
        if worst < 0:
            ctx.fatal = f"{self.name}: {ErrorCode.OBJECT_STATE}"
            return self.fail(f"{ErrorCode.OBJECT_STATE}: the planned leg would break the {which} constraint "
                             f"by {-worst:.1f} deg")
        self.feedback_message = f"keeps {len(ctx.plan.constraints)} constraint(s)" if ctx.plan.constraints else ""
        return Status.SUCCESS
