"""Planned legs that would break an object-state constraint are not executed: the scripted turn to
the person tips the object 22.9 deg, so an upright bound of 15 deg stops the handover after the
lift (keeping the object), one of 30 deg lets it through."""

from __future__ import annotations

import numpy as np

from services.robot_bridge.kinematics import panda_tcp_pose
from shared.wire.bridge import PoseConstraint
from tests.robot_bridge.conftest import Bench
from tests.robot_bridge.scripted import Q_GRASP, Q_LIFT, ScriptedPlanSource

UP_AT_GRASP = panda_tcp_pose(Q_GRASP)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def upright(bound_deg: float) -> PoseConstraint:
    return PoseConstraint(kind="upright", bound_deg=bound_deg, axis_grip=UP_AT_GRASP, part="body")


async def test_a_turn_that_would_tip_the_mug_is_not_executed(bench: Bench) -> None:
    ctx = await bench.run(ScriptedPlanSource(constraints=[upright(15.0)]))
    assert ctx.outcome == "aborted"
    assert "turn keeps the object's state" in ctx.reason and "OBJECT_STATE" in ctx.reason
    assert "upright body constraint by 7.9 deg" in ctx.reason
    assert np.allclose(bench.drivers.arm.state().q, Q_LIFT)  # lifted, never turned
    assert bench.drivers.gripper.state().holding


async def test_a_turn_within_the_bound_goes_ahead(bench: Bench) -> None:
    ctx = await bench.run(ScriptedPlanSource(constraints=[upright(30.0)], follow=True))
    assert ctx.outcome == "succeeded", ctx.reason
