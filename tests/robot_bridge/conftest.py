from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from services.robot_bridge.drivers.base import Drivers
from services.robot_bridge.drivers.sim import make_sim_drivers
from services.robot_bridge.events import EventLog
from services.robot_bridge.motion import MotionConfig, MotionController
from services.robot_bridge.tree import HandoverCommand, HandoverContext, HandoverRun, PlanSource, TreeConfig
from services.robot_bridge.watchdog import ServiceWatch
from shared.wire.common import Frame
from tests.robot_bridge.scripted import HAND_WORLD, planner_verifier

#: Short timeouts so that failure paths finish quickly.
FAST_TREE = TreeConfig(tick_period_s=0.01, plan_backoff_s=0.01, hand_timeout_s=1.5, hand_attempts=2,
                       release_timeout_s=3.0, handover_timeout_s=30.0)


def tiny_frame() -> Frame:
    return Frame(rgb=np.zeros((4, 4, 3), np.uint8), depth=np.ones((4, 4), np.float32), K=np.eye(3))


@dataclass
class Bench:
    """A bridge without the bus: sim drivers, event log, motion controller (supervised)."""

    drivers: Drivers
    events: EventLog
    watch: ServiceWatch
    motion: MotionController

    def context(self, source: PlanSource, config: TreeConfig = FAST_TREE, handover_id: str = "h1") -> HandoverContext:
        self.events.handover_id = handover_id
        command = HandoverCommand(handover_id, "mug", "drink", frame=tiny_frame())
        return HandoverContext(command, self.drivers, self.motion, self.events, source, config)

    async def run(self, source: PlanSource, config: TreeConfig = FAST_TREE) -> HandoverContext:
        ctx = self.context(source, config)
        await asyncio.wait_for(HandoverRun(ctx).run(), 40)
        return ctx

    def events_of(self, kind: str, **match: str) -> list[Any]:
        return [e for e in self.events.history
                if e.kind == kind and all(getattr(e, k) == v for k, v in match.items())]


@pytest.fixture
async def bench_factory() -> AsyncIterator[Callable[..., Bench]]:
    tasks: list[asyncio.Task[None]] = []

    def make(watch: tuple[str, ...] = (), motion: MotionConfig | None = None, **sim: Any) -> Bench:
        options = {"hand_world": HAND_WORLD, "appear_after_s": 0.1, "pull_after_s": 0.1, "gripper_speed_m_s": 0.5,
                   **sim}
        drivers = make_sim_drivers(**options)
        events = EventLog()
        service_watch = ServiceWatch(watch)
        # a generous keepalive: a loaded test machine must not stop the arm by loop lag alone
        controller = MotionController(drivers.arm, "r1", events, service_watch, motion or MotionConfig(keepalive_s=1.0),
                                      planner_verifier())
        tasks.append(asyncio.create_task(controller.supervise()))
        return Bench(drivers, events, service_watch, controller)

    yield make
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


@pytest.fixture
async def bench(bench_factory: Callable[..., Bench]) -> Bench:
    return bench_factory()
