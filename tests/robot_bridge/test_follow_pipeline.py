"""The real pipeline's handover follows the hand: the four offboard services (perception, the offline
reasoner, transfer, the grasp planner with its signing key) over a real zenoh router, the bridge's own
plan source, the handover tree on the sim driver whose person reaches with a moving hand. The
planner's signed servo permit reaches the tree, which re-targets and releases.

The transfer runs its no-network lookup on the hammer's exemplar only (its network's start, 60 s
here, is not what this tests); the arm moves in real time (about 8 s of the test's 25 s)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np

from database.scenes import bundled_scene
from services.grasp_planner.service import GraspPlannerService, GraspPlannerSettings
from services.llm_reasoner.service import ReasonerService
from services.llm_reasoner.settings import ReasonerSettings
from services.perception.service import PerceptionService
from services.robot_bridge.plan_source import PipelinePlanSource
from services.robot_bridge.tree import HandoverCommand, HandoverContext, HandoverRun
from services.transfer.service import TransferService, TransferSettings
from shared.bus import Bus
from shared.scene import load_scene, scene_to_frame
from tests.helpers import client_settings, peer_settings, running, wait_healthy
from tests.robot_bridge.conftest import FAST_TREE, Bench
from tests.robot_bridge.scripted import PLANNER_SIGNING_KEY

#: Where the person stands and reaches to (the planner presents there; the hand moves around it).
PERSON = np.array([0.5, 0.15, 0.45])


async def test_the_pipeline_s_plan_carries_the_planner_s_permit_and_the_handover_follows_the_hand(
        router_endpoint: str, bench_factory: Callable[..., Bench]) -> None:
    path, target, task = bundled_scene("hammer_table")
    frame = scene_to_frame(load_scene(path))
    peer = peer_settings(router_endpoint)
    async with contextlib.AsyncExitStack() as stack:
        await stack.enter_async_context(running(PerceptionService, peer))
        await stack.enter_async_context(running(ReasonerService, peer, ReasonerSettings(provider="offline",
                                                                                         audit_log="off")))
        await stack.enter_async_context(running(TransferService, peer, TransferSettings(method="xyz_nearest",
                                                                                       exemplars=["hammer-hammer"])))
        await stack.enter_async_context(running(GraspPlannerService, peer,
                                                GraspPlannerSettings(signing_key=PLANNER_SIGNING_KEY)))
        bus = await stack.enter_async_context(await Bus.open(client_settings(router_endpoint)))
        for service in ("perception", "llm-reasoner", "transfer", "grasp-planner"):
            await wait_healthy(bus, service)
        bench = bench_factory(hand_world=PERSON, reach_seed=5, appear_after_s=0.0, pull_after_s=0.3)
        bench.events.handover_id = "h-follow"
        command = HandoverCommand("h-follow", target, task, frame=frame, person_position_world=PERSON)
        ctx = HandoverContext(command, bench.drivers, bench.motion, bench.events, PipelinePlanSource(bus), FAST_TREE)
        outcome = await HandoverRun(ctx).run()
    assert outcome == "succeeded", ctx.reason
    assert ctx.plan is not None and ctx.plan.servo_permit is not None
    assert ctx.plan.servo_permit.plan_id == "h-follow"
    np.testing.assert_allclose(ctx.plan.servo_permit.centre_world, ctx.plan.T_world_handover[:3, 3])
    assert not bench.events_of("safety"), [e.message for e in bench.events_of("safety")]
    started = [e.node for e in bench.events_of("motion", status="started")]
    assert started == ["approach", "grasp", "lift", "to_person"], started  # no one-shot "present" / "retreat"
    assert bench.motion.segments > 6  # then the bridge's own segments: following, and the retreat
    assert not bench.drivers.gripper.state().holding  # released on the pull
