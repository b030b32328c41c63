"""The bridge service over a real zenoh router: handover command -> tree in sim -> signed events; the
motion key refuses what the planner's key did not sign, and paths outside the limits; stale commands
and offboard outages stop motion."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest

from services.robot_bridge.safety import LIMIT_CODES
from services.robot_bridge.service import BridgeSettings, RobotBridgeService
from services.robot_bridge.tree import PlanSource
from shared.bus import Bus, RemoteError, Subscription
from shared.channels import health, rpc, stream
from shared.errors import ErrorCode
from shared.messages import new_id
from shared.scene import load_scene
from shared.signing import SignatureError, Signer, Verifier
from shared.wire.bridge import BridgeEvent, BridgeStatusRequest, ExecuteRequest, HandoverRequest, MotionHeartbeat
from shared.wire.common import HealthRequest, JointTrajectory
from tests.helpers import REPO, peer_settings, running, spawn, stop_process, wait_healthy
from tests.robot_bridge.conftest import tiny_frame
from tests.robot_bridge.scripted import (
    BRIDGE_PUBLIC_KEY,
    BRIDGE_SIGNING_KEY,
    HAND_WORLD,
    PLANNER_PUBLIC_KEY,
    PLANNER_SIGNER,
    Q_PERSON,
    ScriptedPlanSource,
    heartbeat,
    min_jerk,
)
from tests.robot_bridge.test_safety import between_samples


class ScriptedBridge(RobotBridgeService):
    """The real service with the scripted plan source in place of the pipeline client."""

    source = ScriptedPlanSource()

    def make_plan_source(self) -> PlanSource:
        return self.source


def settings(**kw: object) -> BridgeSettings:
    fast = {"sim_hand_world": HAND_WORLD.tolist(), "sim_appear_after_s": 0.1, "sim_pull_after_s": 0.1,
            "sim_gripper_speed_m_s": 0.5, "tick_period_s": 0.01, "plan_backoff_s": 0.01,
            "watch_services": ["grasp-planner"], "keepalive_s": 1.0,
            "planner_key": [PLANNER_PUBLIC_KEY], "signing_key": BRIDGE_SIGNING_KEY}
    return BridgeSettings(**{**fast, **kw})


@contextlib.asynccontextmanager
async def bridge(router: str, **kw: object) -> AsyncIterator[tuple[RobotBridgeService, Bus, Subscription]]:
    ScriptedBridge.source = ScriptedPlanSource()
    async with running(ScriptedBridge, peer_settings(router), settings(**kw)) as svc, \
            await Bus.open(peer_settings(router), "cli") as cli:
        events = cli.subscribe(stream("robot-bridge", "events"))
        await asyncio.sleep(0.3)  # let the subscription reach the bridge
        yield svc, cli, events


@contextlib.asynccontextmanager
async def planner_bus(router: str) -> AsyncIterator[Bus]:
    """A fresh session named grasp-planner (the name gives it no authority), once the bridge answers
    it: a query sent before the router's routes reach a new session finds no responder."""
    async with await Bus.open(peer_settings(router), "grasp-planner") as bus:
        await wait_healthy(bus, "robot-bridge")
        yield bus


async def wait_event(events: Subscription, timeout_s: float = 20.0, **match: str) -> BridgeEvent:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        event, _ = await asyncio.wait_for(events.__anext__(), left)
        if all(getattr(event, k) == v for k, v in match.items()):
            return event
    raise TimeoutError(f"no event {match}")


async def status(cli: Bus, handover_id: str | None = None):
    return await cli.call(rpc("robot-bridge", "status"), BridgeStatusRequest(handover_id=handover_id))


async def test_a_commanded_handover_runs_the_tree_in_sim_and_publishes_events(router_endpoint: str) -> None:
    scene = REPO / "database" / "scenes" / "mug_table.npz"
    if not scene.is_file():
        pytest.skip(f"bundled scene {scene} absent")
    async with bridge(router_endpoint) as (svc, cli, events):
        assert (await status(cli)).state == "idle"
        reply = await cli.call(rpc("robot-bridge", "handover"),
                               HandoverRequest(object_name="mug", task="drink", scene=str(scene)))
        assert reply.accepted
        with pytest.raises(RemoteError) as busy:
            await cli.call(rpc("robot-bridge", "handover"), HandoverRequest(object_name="mug", task="drink"))
        assert busy.value.code == ErrorCode.FAILED_PRECONDITION
        running_now = await status(cli, reply.handover_id)
        assert running_now.state == "running" and running_now.phase  # the innermost running node
        first = await wait_event(events, kind="handover", status="accepted")
        done = await wait_event(events, kind="handover", handover_id=reply.handover_id, status="succeeded")
        assert first.handover_id == reply.handover_id and done.seq > first.seq
        events_key = Verifier.from_files([BRIDGE_PUBLIC_KEY])
        assert events_key.verify(first).key_id == events_key.verify(done).key_id  # signed by the bridge
        final, meta = await cli.call_with_meta(rpc("robot-bridge", "status"),
                                               BridgeStatusRequest(handover_id=reply.handover_id))
        assert (final.state, final.holding, final.motion) == ("succeeded", False, "finished")
        # the bridge's word on the arm and the outcome, as the answer to this request and no other
        assert events_key.verify(final, answers=meta.id).key_id == first.signature.key_id
        with pytest.raises(SignatureError) as replayed:
            events_key.verify(final, answers=new_id())
        assert replayed.value.code == ErrorCode.SIGNATURE_WRONG_REQUEST
        assert np.allclose(final.q, Q_PERSON)
        served = load_scene(scene).rgb.shape
        assert ScriptedBridge.source.requests[0].frame.rgb.shape == served  # the sim camera served the scene
        seen = [e for e in svc.events.of(reply.handover_id) if e.kind == "node" and e.status == "SUCCESS"]
        assert {"request plan", "close", "look for hand", "present", "release", "retreat"} <= {e.node for e in seen}


async def test_bad_handover_commands_get_coded_errors(router_endpoint: str) -> None:
    async with bridge(router_endpoint) as (_, cli, _events):
        with pytest.raises(RemoteError) as missing:
            await cli.call(rpc("robot-bridge", "handover"),
                           HandoverRequest(object_name="mug", task="drink", scene="/nonexistent/scene.npz"))
        assert missing.value.code == ErrorCode.NOT_FOUND
        with pytest.raises(RemoteError) as unknown:
            await status(cli, "no-such-id")
        assert unknown.value.code == ErrorCode.NOT_FOUND


async def test_an_aborted_handover_is_reported_and_a_held_object_blocks_the_next(router_endpoint: str) -> None:
    async with bridge(router_endpoint, sim_hand_world=None, hand_timeout_s=0.3, hand_attempts=1) as (_, cli, events):
        reply = await cli.call(rpc("robot-bridge", "handover"),
                               HandoverRequest(object_name="mug", task="drink", frame=tiny_frame()))
        aborted = await wait_event(events, kind="handover", handover_id=reply.handover_id, status="aborted")
        assert "detect hand" in aborted.message
        after = await status(cli, reply.handover_id)
        assert (after.state, after.holding) == ("aborted", True) and after.motion != "moving"
        with pytest.raises(RemoteError) as refused:
            await cli.call(rpc("robot-bridge", "handover"),
                           HandoverRequest(object_name="mug", task="drink", frame=tiny_frame()))
        assert refused.value.code == ErrorCode.FAILED_PRECONDITION and "holds" in refused.value.message


async def test_motion_not_signed_by_the_planner_is_ignored_and_reported(router_endpoint: str) -> None:
    async with bridge(router_endpoint) as (_, cli, events), \
            planner_bus(router_endpoint) as impostor:
        q0 = (await status(cli)).q
        answer = PLANNER_SIGNER.signed(min_jerk(q0, Q_PERSON, 0.5, signer=None), valid_for_s=30, request_id="r1")
        good = min_jerk(q0, Q_PERSON, 0.5)
        assert good.signature is not None

        def with_sig(**change: object) -> JointTrajectory:
            return good.model_copy(update={"signature": good.signature.model_copy(update=change)})

        forged = {"SIGNATURE_MISSING": min_jerk(q0, Q_PERSON, 0.5, signer=None),
                  "SIGNATURE_MALFORMED": with_sig(sig=b"\0" * 10),
                  "SIGNATURE_EXPIRED": with_sig(valid_until_ns=1),
                  "SIGNATURE_UNKNOWN_KEY": min_jerk(q0, Q_PERSON, 0.5, signer=Signer.generate()),
                  "SIGNATURE_INVALID": min_jerk(q0, Q_PERSON, 0.5).model_copy(update={"label": "altered"}),
                  "SIGNATURE_NOT_A_COMMAND": answer}  # planned for somebody's request, passed off as a command
        for signature_code, traj in forged.items():  # the impostor calls itself grasp-planner: it counts for nothing
            with pytest.raises(RemoteError) as refused:
                await impostor.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=traj))
            expired = signature_code == "SIGNATURE_EXPIRED"  # whoever signed it: refused as expired
            assert refused.value.code == (ErrorCode.TRAJECTORY_EXPIRED if expired else ErrorCode.PERMISSION_DENIED)
            assert refused.value.details["signature"] == signature_code
            event = await wait_event(events, kind="safety",
                                     status=ErrorCode.TRAJECTORY_EXPIRED if expired else "NOT_THE_PLANNER")
            assert event.details["source"] == impostor.src and event.details["signature"] == signature_code
        for oversize in (with_sig(sig=b"\0" * 2_000_000), with_sig(key_id="k" * 100_000)):
            with pytest.raises(RemoteError) as refused:  # refused when decoded, before the bridge sees it
                await impostor.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=oversize))
            assert refused.value.code in (ErrorCode.INVALID_ARGUMENT, ErrorCode.PAYLOAD_TOO_LARGE)
        assert (await status(cli)).motion == "idle"
        # what the planner's key signed moves the arm, whoever forwards it, once
        signed = min_jerk(q0, Q_PERSON, 0.5, plan_id="p1")
        assert (await cli.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=signed))).accepted
        await wait_event(events, kind="motion", status="started")
        with pytest.raises(RemoteError) as replayed:
            await impostor.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=signed))
        assert replayed.value.details["signature"] == "SIGNATURE_REPLAYED"
        beat = heartbeat("p1")
        for _ in range(2):  # a captured heartbeat sent again keeps nothing alive
            await impostor.publish(stream("robot-bridge", "heartbeat"), beat)
            await asyncio.sleep(0.1)  # a latest-only stream: one at a time
        ignored = await wait_event(events, kind="safety", status="NOT_THE_PLANNER", node="")  # not execute's
        assert ignored.details["signature"] == "SIGNATURE_REPLAYED" and "heartbeat ignored" in ignored.message


@pytest.mark.parametrize("name", list(between_samples()))
async def test_paths_outside_the_limits_between_samples_are_refused_and_nothing_moves(
        router_endpoint: str, name: str) -> None:
    async with bridge(router_endpoint) as (_, cli, events), \
            planner_bus(router_endpoint) as planner:
        before = await status(cli)
        with pytest.raises(RemoteError) as refused:
            await planner.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=between_samples()[name]))
        assert refused.value.code in LIMIT_CODES, refused.value
        event = await wait_event(events, kind="safety")
        assert event.status == refused.value.code
        await asyncio.sleep(0.2)
        after = await status(cli)
        assert after.motion == "idle" and np.array_equal(after.q, before.q)


async def test_stale_commands_from_the_planner_stop_motion(router_endpoint: str) -> None:
    async with bridge(router_endpoint, command_timeout_s=0.5) as (_, cli, events), \
            planner_bus(router_endpoint) as planner:
        q0 = (await status(cli)).q
        traj = min_jerk(q0, Q_PERSON, 1.0, plan_id="p1")
        reply = await planner.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=traj))
        assert reply.accepted and reply.plan_id == "p1"
        await wait_event(events, kind="motion", status="started")
        await cli.publish(stream("robot-bridge", "heartbeat"), MotionHeartbeat(plan_id="p1"))  # unsigned
        ignored = await wait_event(events, kind="safety", status="NOT_THE_PLANNER")
        assert ignored.details["plan_id"] == "p1" and "heartbeat ignored" in ignored.message
        stop = await wait_event(events, kind="safety", status="stopped")  # no heartbeat of the planner came
        assert "stale" in stop.message
        after = await status(cli)
        assert after.motion == "stopped" and not np.allclose(after.q, Q_PERSON)
        # with heartbeats the same kind of command runs to its end
        traj = min_jerk(after.q, Q_PERSON, 1.0, plan_id="p2")

        async def beat() -> None:
            while True:
                await planner.publish(stream("robot-bridge", "heartbeat"), heartbeat("p2"))
                await asyncio.sleep(0.05)

        beating = asyncio.create_task(beat())
        try:
            await planner.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=traj))
            for _ in range(100):
                if (await status(cli)).motion != "moving":
                    break
                await asyncio.sleep(0.1)
        finally:
            beating.cancel()
        final = await status(cli)
        assert final.motion == "finished" and np.allclose(final.q, Q_PERSON)


async def test_an_offboard_outage_stops_motion_and_the_bridge_resumes_when_it_returns(router_endpoint: str) -> None:
    async with bridge(router_endpoint) as (_, cli, events):
        planner = await Bus.open(peer_settings(router_endpoint), "grasp-planner")
        planner.declare_alive("grasp-planner")
        beating: asyncio.Task[None] | None = None
        try:
            await wait_healthy(planner, "robot-bridge")
            await asyncio.sleep(0.3)
            traj = min_jerk((await status(cli)).q, Q_PERSON, 3.0, plan_id="p1")
            await planner.call(rpc("robot-bridge", "execute"), ExecuteRequest(trajectory=traj))

            async def beat() -> None:
                while True:
                    await planner.publish(stream("robot-bridge", "heartbeat"), heartbeat("p1"))
                    await asyncio.sleep(0.05)

            beating = asyncio.create_task(beat())
            await asyncio.sleep(0.5)
            assert (await status(cli)).motion == "moving"
            beating.cancel()
            await planner.close()  # the planner's host drops off: its liveliness token goes
            gone = await wait_event(events, kind="outage", status="gone")
            assert gone.node == "grasp-planner"
            after = await status(cli)
            assert after.motion == "stopped" and after.outage == ["grasp-planner"]
            with pytest.raises(RemoteError) as refused:
                await cli.call(rpc("robot-bridge", "handover"), HandoverRequest(object_name="mug", task="drink"))
            assert refused.value.code == ErrorCode.UNAVAILABLE and refused.value.retryable
        finally:
            if beating is not None:
                beating.cancel()
            await planner.close()
        async with await Bus.open(peer_settings(router_endpoint), "grasp-planner") as planner2:
            planner2.declare_alive("grasp-planner")
            await wait_event(events, kind="outage", status="back")
            assert (await status(cli)).outage == []
            reply = await cli.call(rpc("robot-bridge", "handover"),
                                   HandoverRequest(object_name="mug", task="drink", frame=tiny_frame()))
            await wait_event(events, kind="handover", handover_id=reply.handover_id, status="succeeded")


async def test_the_bridge_runs_as_a_process_and_refuses_handovers_without_a_plan_source(router_endpoint: str) -> None:
    bus_settings = peer_settings(router_endpoint)
    proc = spawn("services.robot_bridge", bus_settings, env={"AFT_BRIDGE_PLAN_SOURCE": "no.such.module:Source"})
    try:
        async with await Bus.open(peer_settings(router_endpoint), "cli") as cli:
            await wait_healthy(cli, "robot-bridge")
            health_reply = await cli.call(health("robot-bridge"), HealthRequest())
            assert "unavailable" in health_reply.details["plan_source"] and health_reply.details["driver"] == "sim"
            with pytest.raises(RemoteError) as refused:
                await cli.call(rpc("robot-bridge", "handover"), HandoverRequest(object_name="mug", task="drink"))
            assert refused.value.code == ErrorCode.UNAVAILABLE and "no.such.module" in refused.value.message
    finally:
        assert stop_process(proc) == 0
