"""Staleness: the commander watchdog, the liveliness watch, and motion stopping when either fires."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from services.robot_bridge.motion import MotionConfig
from services.robot_bridge.watchdog import ServiceWatch, Watchdog
from shared.robot import PANDA_READY_Q
from tests.robot_bridge.scripted import PLANNER_KEY, PLANNER_SOURCE, Q_PERSON, min_jerk


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_watchdog_fires_only_for_a_silent_armed_commander() -> None:
    clock = FakeClock()
    dog = Watchdog(0.5, clock)
    assert dog.stale() is None  # nothing armed
    dog.arm("planner:p1")
    clock.t += 0.4
    assert dog.stale() is None
    assert not dog.feed("cli:x")  # somebody else's feed does not count
    clock.t += 0.2
    assert "planner:p1" in (dog.stale() or "")
    assert dog.feed("planner:p1") and dog.stale() is None
    dog.disarm()
    clock.t += 10
    assert dog.stale() is None


def test_service_watch_reports_gone_and_back_per_service() -> None:
    watch = ServiceWatch(["transfer", "grasp-planner"])
    assert watch.update(True, "transfer", "a") is None and watch.update(True, "transfer", "b") is None
    assert watch.update(True, "robot-bridge", "me") is None  # not watched
    assert watch.update(False, "transfer", "a") is None  # a replica is left
    assert watch.update(False, "transfer", "b") == "gone" and watch.gone == ["transfer"]
    assert watch.update(True, "transfer", "c") == "back" and watch.gone == []
    assert watch.update(False, "grasp-planner", "x") is None  # never seen: not an outage


async def test_stale_commands_stop_motion(bench_factory) -> None:
    bench = bench_factory(motion=MotionConfig(command_timeout_s=0.15, keepalive_s=1.0))
    traj = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0, plan_id="p1")
    assert bench.motion.submit(traj, key=PLANNER_KEY, source=PLANNER_SOURCE, commander="planner:p1").ok
    await asyncio.sleep(0.4)  # no heartbeat
    state = bench.drivers.arm.state()
    assert state.motion == "stopped" and "stale" in state.stop_reason
    assert not np.allclose(state.q, Q_PERSON) and not np.allclose(state.q, PANDA_READY_Q)
    q_stopped = state.q.copy()
    await asyncio.sleep(0.1)
    assert np.allclose(bench.drivers.arm.state().q, q_stopped)  # and it stays there
    assert bench.events_of("safety", status="stopped")


async def test_fresh_heartbeats_keep_motion_going(bench_factory) -> None:
    bench = bench_factory(motion=MotionConfig(command_timeout_s=0.5, keepalive_s=1.0))
    traj = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0, plan_id="p1")
    assert bench.motion.submit(traj, key=PLANNER_KEY, source=PLANNER_SOURCE, commander="planner:p1").ok
    for _ in range(300):
        if bench.drivers.arm.state().motion != "moving":
            break
        bench.motion.feed("planner:p1")
        await asyncio.sleep(0.05)
    assert bench.drivers.arm.state().motion == "finished"
    assert np.allclose(bench.drivers.arm.state().q, Q_PERSON)


async def test_a_stalled_bridge_is_stopped_by_the_driver_itself(bench_factory) -> None:
    bench = bench_factory(motion=MotionConfig(keepalive_s=0.1))
    traj = min_jerk(PANDA_READY_Q, Q_PERSON, 1.0, plan_id="p1")
    assert bench.motion.submit(traj, key=PLANNER_KEY, source=PLANNER_SOURCE, commander="planner:p1").ok
    time.sleep(0.3)  # the event loop is blocked: no supervision, no keepalive
    state = bench.drivers.arm.state()
    assert state.motion == "stopped" and state.stop_reason == "keepalive deadline passed"
    progress = np.linalg.norm(state.q - PANDA_READY_Q) / np.linalg.norm(Q_PERSON - PANDA_READY_Q)
    assert progress < 0.05  # stopped ~0.1 s in, at the deadline, not 0.3 s in when looked at


async def test_an_outage_refuses_new_motion_until_the_service_returns(bench_factory) -> None:
    bench = bench_factory(watch=("grasp-planner",))
    bench.watch.update(True, "grasp-planner", "p")
    bench.watch.update(False, "grasp-planner", "p")
    traj = min_jerk(PANDA_READY_Q, Q_PERSON, 0.2, plan_id="p1")
    verdict = bench.motion.submit(traj, key=PLANNER_KEY, source=PLANNER_SOURCE, commander="planner:p1")
    assert verdict.code == "OFFBOARD_OUTAGE" and bench.drivers.arm.state().motion == "idle"
    bench.watch.update(True, "grasp-planner", "q")
    assert bench.motion.submit(traj, key=PLANNER_KEY, source=PLANNER_SOURCE, commander="planner:p1").ok
