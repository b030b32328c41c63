"""The handover tree in sim with a scripted plan source: success, retries, safe aborts, timeouts."""

from __future__ import annotations

import asyncio
from dataclasses import replace

import numpy as np
import pytest

from services.robot_bridge.tree import HandoverRun
from shared.robot import PANDA_READY_Q
from shared.signing import Signer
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


@pytest.mark.parametrize(("signer", "signature_code"), [(Signer.generate(), "SIGNATURE_UNKNOWN_KEY"),
                                                        (None, "SIGNATURE_MISSING")], ids=["other key", "unsigned"])
async def test_trajectories_not_signed_by_the_planner_are_ignored_and_reported(
        bench: Bench, signer: Signer | None, signature_code: str) -> None:
    source = ScriptedPlanSource(signer=signer)  # says it is the planner (source, key): only the signature counts
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted"
    assert "NOT_THE_PLANNER" in ctx.reason
    refusals = bench.events_of("safety", status="NOT_THE_PLANNER")
    assert refusals and refusals[0].details["signature"] == signature_code
    assert refusals[0].details["source"] == source.source
    assert bench.drivers.arm.state().motion == "idle"
    assert np.allclose(bench.drivers.arm.state().q, PANDA_READY_Q)


async def start_and_cut_the_planner(bench: Bench, source: ScriptedPlanSource,
                                    config=FAST_TREE) -> tuple[asyncio.Task[str], object]:
    """Run the tree; once the arm moves, the planner's liveliness goes."""
    bench.watch.update(True, "grasp-planner", "p1")
    ctx = bench.context(source, config)
    run = asyncio.create_task(HandoverRun(ctx).run())
    for _ in range(500):
        if bench.drivers.arm.state().motion == "moving":
            break
        await asyncio.sleep(0.01)
    assert bench.drivers.arm.state().motion == "moving"
    bench.watch.update(False, "grasp-planner", "p1")
    return run, ctx


async def test_an_outage_pauses_motion_and_the_handover_resumes_when_the_planner_returns(bench_factory) -> None:
    bench = bench_factory(watch=("grasp-planner",))
    source = ScriptedPlanSource(duration_s=0.5)
    run, ctx = await start_and_cut_the_planner(bench, source)
    await asyncio.sleep(0.2)
    state = bench.drivers.arm.state()
    assert state.motion == "stopped" and "grasp-planner" in state.stop_reason
    q_paused = state.q.copy()
    await asyncio.sleep(0.2)
    assert np.allclose(bench.drivers.arm.state().q, q_paused) and source.motion_calls == 0  # holds while gone
    bench.watch.update(True, "grasp-planner", "p2")
    assert await asyncio.wait_for(run, 30) == "succeeded", ctx.reason
    assert source.motion_calls == 1 and source.plan_calls == 1  # the rest was planned, not the whole handover
    paused = bench.events_of("motion", status="paused")
    assert len(paused) == 1 and paused[0].message.startswith("stopped: offboard services gone")
    assert bench.events_of("motion", status="resuming")[0].seq > paused[0].seq


async def test_an_outage_that_lasts_aborts_safely(bench_factory) -> None:
    bench = bench_factory(watch=("grasp-planner",))
    source = ScriptedPlanSource(duration_s=1.0)
    run, ctx = await start_and_cut_the_planner(bench, source, replace(FAST_TREE, outage_timeout_s=0.3))
    assert await asyncio.wait_for(run, 30) == "aborted"
    assert "gone: grasp-planner" in ctx.reason
    interrupted = bench.events_of("node", node="approach", status="FAILURE")
    assert interrupted and "still gone: grasp-planner" in interrupted[0].message
    assert bench.drivers.arm.state().motion == "stopped" and source.motion_calls == 0


async def test_a_plan_failure_retrying_cannot_fix_aborts_at_once(bench: Bench) -> None:
    source = ScriptedPlanSource(always_fail=True, retryable=False)
    ctx = await bench.run(source)
    assert ctx.outcome == "aborted" and source.plan_calls == 1
    assert "request plan" in ctx.reason


async def test_an_expired_trajectory_is_replanned_from_where_the_arm_stands(bench: Bench) -> None:
    source = ScriptedPlanSource(valid_for_s=0.5)  # the plan's to_person expires before the lift ends
    ctx = await bench.run(source)
    assert ctx.outcome == "succeeded", ctx.reason
    expired = bench.events_of("safety", status="TRAJECTORY_EXPIRED")
    assert expired and source.motion_calls == len(expired)
