"""The handover tree in sim with a scripted plan source: success, retries, safe aborts, timeouts."""

from __future__ import annotations

import asyncio
from dataclasses import replace

import numpy as np

from services.robot_bridge.drivers.sim import PANDA_READY_Q
from services.robot_bridge.tree import HandoverRun
from tests.robot_bridge.conftest import FAST_TREE, Bench
from tests.robot_bridge.scripted import Q_PERSON, ScriptedPlanSource


def statuses(bench: Bench, node: str) -> list[str]:
    return [e.status for e in bench.events_of("node", node=node)]


async def test_success_path_hands_the_object_over_and_retreats(bench: Bench) -> None:
    source = ScriptedPlanSource()
    ctx = await bench.run(source)
    assert ctx.outcome == "succeeded", ctx.reason
    assert (source.plan_calls, source.handover_calls) == (1, 1)
    # the person took it and the robot retreated to the pose facing the person
    assert not bench.drivers.gripper.state().holding
    assert np.allclose(bench.drivers.arm.state().q, Q_PERSON)
    assert bench.drivers.arm.state().motion == "finished"
    assert np.allclose(ctx.hand_world, bench.drivers.person.hand_world)
    for node in ("receive command", "request plan", "approach", "grasp", "close", "lift", "turn to the person",
                 "look for hand", "present", "hold for the person", "release", "retreat", "done"):
        assert statuses(bench, node)[-1] == "SUCCESS", node
    # the steps ran in the order of the handover, each started and ended
    finished = [e.node for e in bench.events_of("motion", status="finished")]
    labels = [e.node for e in bench.events_of("motion", status="started")]
    assert labels == ["approach", "grasp", "lift", "to_person", "present", "retreat"]
    assert finished == labels
    assert [e.seq for e in bench.events.history] == sorted(e.seq for e in bench.events.history)


async def test_a_failed_plan_is_retried(bench: Bench) -> None:
    source = ScriptedPlanSource(fail_plans=1)
    ctx = await bench.run(source)
    assert ctx.outcome == "succeeded", ctx.reason
    assert source.plan_calls == 2
    assert statuses(bench, "request plan")[:3] == ["RUNNING", "FAILURE", "RUNNING"]
    assert "scripted failure 1" in bench.events_of("node", node="request plan", status="FAILURE")[0].message


async def test_repeated_plan_failure_aborts_without_moving(bench: Bench) -> None:
    source = ScriptedPlanSource(always_fail=True)
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted"
    assert "request plan" in ctx.reason and "UNAVAILABLE" in ctx.reason
    assert source.plan_calls == FAST_TREE.plan_attempts * FAST_TREE.grasp_attempts
    assert bench.drivers.arm.state().motion == "idle"
    assert np.allclose(bench.drivers.arm.state().q, PANDA_READY_Q)
    assert statuses(bench, "safe abort") == ["SUCCESS"]


async def test_missed_grasps_replan_then_abort_with_a_safe_stop(bench_factory) -> None:
    bench = bench_factory(miss_grasps=10)
    source = ScriptedPlanSource()
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted"
    assert "closed on nothing" in ctx.reason
    assert source.plan_calls == FAST_TREE.grasp_attempts  # one re-plan per missed grasp
    assert statuses(bench, "close").count("FAILURE") == FAST_TREE.grasp_attempts
    # the second plan started from where the first attempt left the arm
    assert not np.allclose(source.requests[1].q_start, source.requests[0].q_start)
    assert bench.drivers.arm.state().motion != "moving"
    assert not bench.drivers.gripper.state().holding


async def test_hand_detection_times_out_and_the_robot_stops_holding_the_object(bench_factory) -> None:
    bench = bench_factory(hand_world=None)  # nobody comes to take it
    source = ScriptedPlanSource()
    ctx = await bench.run(source, replace(FAST_TREE, hand_timeout_s=0.4))
    assert ctx.outcome == "aborted"
    assert "detect hand" in ctx.reason and "timed out" in ctx.reason
    assert statuses(bench, "detect hand").count("FAILURE") == FAST_TREE.hand_attempts
    assert source.handover_calls == 0
    assert bench.drivers.gripper.state().holding  # never drop the object
    state = bench.drivers.arm.state()
    assert state.motion != "moving" and np.allclose(state.q, Q_PERSON)


async def test_trajectories_not_from_the_planner_are_ignored_and_reported(bench: Bench) -> None:
    source = ScriptedPlanSource(source="cli/intruder")
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted"
    assert "NOT_THE_PLANNER" in ctx.reason
    refusals = bench.events_of("safety", status="NOT_THE_PLANNER")
    assert refusals and refusals[0].details["source"] == "cli/intruder"
    assert bench.drivers.arm.state().motion == "idle"
    assert np.allclose(bench.drivers.arm.state().q, PANDA_READY_Q)


async def test_an_offboard_outage_stops_motion_and_aborts_safely(bench_factory) -> None:
    bench = bench_factory(watch=("grasp-planner",))
    bench.watch.update(True, "grasp-planner", "p1")
    source = ScriptedPlanSource(duration_s=1.0)
    ctx = bench.context(source)
    run = asyncio.create_task(HandoverRun(ctx).run())
    for _ in range(500):
        if bench.drivers.arm.state().plan_id and bench.drivers.arm.state().motion == "moving":
            break
        await asyncio.sleep(0.01)
    assert bench.drivers.arm.state().motion == "moving"
    bench.watch.update(False, "grasp-planner", "p1")
    bench.motion.supervise_once()
    state = bench.drivers.arm.state()
    assert state.motion == "stopped" and "grasp-planner" in state.stop_reason
    assert await asyncio.wait_for(run, 30) == "aborted"
