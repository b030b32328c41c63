"""The five services as separate processes through a router: a plan and a whole simulated handover
from a rendered scene; on the same default stack a process without the planner's key cannot move the
arm nor pass off events as the bridge's; then the transfer service killed mid-request and brought
back."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time

import numpy as np
import pytest

from cli.demo import ground_truth_check
from cli.handover import run_handover
from cli.stack import open_client
from database.scenes import bundled_scene
from shared.bus import Bus, RemoteError
from shared.channels import rpc, stream
from shared.pipeline import Pipeline
from shared.scene import load_scene, scene_to_frame
from shared.signing import Signer
from shared.wire.bridge import BridgeEvent, BridgeStatusRequest, ExecuteRequest, HandoverRequest, MotionHeartbeat
from shared.wire.planner import PlanTrajectoryRequest, Waypoint
from tests.helpers import local_stack, peer_settings, wait_healthy
from tests.robot_bridge.scripted import min_jerk


@pytest.fixture(scope="module")
def stack():
    """One default local stack (what ``up`` and ``demo`` run) for the tests of this module, in order."""
    with local_stack(healthy_within_s=None) as s:
        yield s


def hammer_scene():
    path, target, task = bundled_scene("hammer_table")
    scene = load_scene(path)
    return scene, scene_to_frame(scene), target, task


async def test_plan_and_handover_across_five_processes_keep_the_persons_part_free(stack):
    scene, frame, target, task = hammer_scene()
    await stack.wait_healthy(180)
    async with await open_client(stack.endpoint) as bus:
        result = await Pipeline(bus).plan(frame, target, task)
        assert result.task.human_parts == ["handle"]
        ok, why = ground_truth_check(scene, result, target, "handle")
        assert ok, why
        outcome = await run_handover(bus, frame, target, task, timeout_s=240)
        assert outcome["state"] == "succeeded", outcome["reason"]
        kinds = {(e["kind"], e["status"]) for e in outcome["events"]}
        assert ("handover", "succeeded") in kinds and ("motion", "finished") in kinds
        # no person named: the planner permits following around its default spot, where the sim hand waits
        assert any(e["kind"] == "motion" and e["node"] == "follow hand" for e in outcome["events"])


async def _status(bus, handover_id: str):
    return await bus.call(rpc("robot-bridge", "status"), BridgeStatusRequest(handover_id=handover_id))


async def _wait_status(bus, handover_id: str, ok, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    status = await _status(bus, handover_id)
    while not ok(status):
        if time.monotonic() > deadline:
            raise AssertionError(f"not reached in {timeout_s} s: {status}")
        await asyncio.sleep(0.1)
        status = await _status(bus, handover_id)
    return status


async def test_without_the_planner_s_key_a_process_moves_nothing_and_its_events_are_rejected(stack):
    _, frame, target, task = hammer_scene()
    await stack.wait_healthy(180)
    async with await open_client(stack.endpoint) as bus, \
            await Bus.open(peer_settings(stack.endpoint), "grasp-planner") as impostor:  # src "grasp-planner/..."
        for service in ("grasp-planner", "robot-bridge"):  # the impostor's new session knows the routes
            await wait_healthy(impostor, service, 60)
        before = await bus.call(rpc("robot-bridge", "status"), BridgeStatusRequest())
        q_goal = before.q + np.array([0.3, 0.1, 0, 0, 0, 0, 0])
        # the planner answers anyone's plan_trajectory (no access control here): signed, as an answer
        answer = await impostor.call(rpc("grasp-planner", "plan_trajectory"), PlanTrajectoryRequest(
            q_start=before.q, waypoints=[Waypoint(label="goal", q=q_goal)]))
        attempts = {"unsigned": min_jerk(before.q, q_goal, 1.0, plan_id="x1", signer=None),
                    "own key": min_jerk(before.q, q_goal, 1.0, plan_id="x2", signer=Signer.generate()),
                    "the planner's answer": answer.trajectory}

        async def beat(plan_id: str) -> None:
            while True:
                await impostor.publish(stream("robot-bridge", "heartbeat"), MotionHeartbeat(plan_id=plan_id))
                await asyncio.sleep(0.05)

        for name, traj in attempts.items():
            beating = asyncio.create_task(beat(traj.plan_id))
            try:
                with pytest.raises(RemoteError) as refused:
                    await impostor.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=traj))
                assert refused.value.code == "PERMISSION_DENIED", name
                await asyncio.sleep(0.3)
            finally:
                beating.cancel()
            after = await bus.call(rpc("robot-bridge", "status"), BridgeStatusRequest())
            assert after.motion == before.motion != "moving" and np.array_equal(after.q, before.q), name

        # forged events ("handover succeeded") while a real handover runs: handover rejects them
        forged = BridgeEvent(seq=0, t_ns=time.time_ns(), kind="handover", status="succeeded", message="forged")

        async def forge() -> None:
            for k in range(40):
                event = forged.model_copy(update={"seq": 10_000 + k})
                await impostor.publish(stream("robot-bridge", "events"),
                                       Signer.generate().signed(event, valid_for_s=5) if k % 2 else event)
                await asyncio.sleep(0.1)

        forging = asyncio.create_task(forge())
        try:
            outcome = await run_handover(bus, frame, target, task, timeout_s=240)
        finally:
            forging.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await forging
        assert outcome["state"] == "succeeded", outcome["reason"]
        rejected = outcome["rejected_events"]
        assert rejected and {r["src"] for r in rejected} == {impostor.src}
        assert {r["code"] for r in rejected} == {"SIGNATURE_MISSING", "SIGNATURE_UNKNOWN_KEY"}
        assert not [e for e in outcome["events"] if e["message"] == "forged"]
        assert ("handover", "succeeded") in {(e["kind"], e["status"]) for e in outcome["events"]}


async def test_transfer_killed_mid_request_stops_safely_and_the_handover_succeeds_after_restart(stack):
    _, frame, target, task = hammer_scene()
    await stack.wait_healthy(180)
    async with await open_client(stack.endpoint) as bus:
        reply = await bus.call(rpc("robot-bridge", "handover"), HandoverRequest(object_name=target, task=task,
                                                                                 frame=frame))
        # the bridge plans at once; transfer is the third stage, a few hundred ms in: kill it there
        await asyncio.sleep(0.6)
        stack.signal("transfer", signal.SIGKILL)
        # a clear failure: the bridge names the service that is gone, and nothing moves meanwhile
        status = await _wait_status(bus, reply.handover_id, lambda s: "transfer" in s.outage or s.state == "aborted",
                                    60)
        assert status.motion != "moving" and not status.holding
        assert "transfer" in status.outage or "transfer" in status.reason, status
        stack.restart("transfer")
        await stack.wait_healthy(180)
        # the interrupted handover resumes once transfer is back (or, had it given up, a new one runs)
        status = await _wait_status(bus, reply.handover_id, lambda s: s.state in ("succeeded", "aborted"), 240)
        if status.state == "aborted":
            outcome = await run_handover(bus, frame, target, task, timeout_s=240)
            assert outcome["state"] == "succeeded", outcome["reason"]
