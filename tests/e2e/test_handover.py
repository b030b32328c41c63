"""The five services as separate processes through a router: a plan and a whole simulated handover
from a rendered scene, then the transfer service killed mid-request and brought back."""

from __future__ import annotations

import asyncio
import signal
import time

import pytest

from cli.demo import ground_truth_check
from cli.handover import run_handover
from cli.stack import LocalStack, open_client
from database.scenes import bundled_scene
from shared.channels import rpc
from shared.pipeline import Pipeline
from shared.scene import load_scene, scene_to_frame
from shared.settings import free_port
from shared.wire.bridge import BridgeStatusRequest, HandoverRequest


@pytest.fixture
def stack():
    s = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}")
    s.start()
    try:
        yield s
    finally:
        s.stop()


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
