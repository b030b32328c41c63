"""A plan whose grasp holds the person's part: refused before the arm moves, unless the command
allows a compromise, and then the person is told which part the robot holds."""

from __future__ import annotations

import asyncio

import numpy as np

from services.robot_bridge.tree import NOT_TASK_COMPLIANT, HandoverRun
from shared.robot import PANDA_READY_Q
from tests.robot_bridge.conftest import Bench
from tests.robot_bridge.scripted import ScriptedPlanSource


async def test_a_plan_that_holds_the_persons_part_is_refused_at_once_without_moving(bench: Bench) -> None:
    source = ScriptedPlanSource(task_compliant=False)
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted"
    assert NOT_TASK_COMPLIANT in ctx.reason and "handle" in ctx.reason
    assert source.plan_calls == 1  # final: re-planning the same scene cannot free the part
    assert bench.drivers.arm.state().motion == "idle"
    assert np.allclose(bench.drivers.arm.state().q, PANDA_READY_Q)
    assert not bench.drivers.gripper.state().holding


async def test_an_allowed_compromise_is_handed_over_and_the_person_is_told_which_part_the_robot_holds(
        bench: Bench) -> None:
    source = ScriptedPlanSource(task_compliant=False)
    ctx = bench.context(source)
    ctx.command.allow_compromise = True
    await asyncio.wait_for(HandoverRun(ctx).run(), 40)
    assert ctx.outcome == "succeeded", ctx.reason
    told = [e.message for e in bench.events_of("node", node="request plan", status="SUCCESS")]
    assert told and "the robot holds the handle" in told[-1]


async def test_a_compliant_plan_says_nothing_about_a_compromise(bench: Bench) -> None:
    ctx = await bench.run(ScriptedPlanSource())
    assert ctx.outcome == "succeeded", ctx.reason
    assert not any("compromise" in e.message for e in bench.events_of("node", node="request plan"))
