"""The handover tree following a moving hand in sim (real time, real signatures, the real gate):
the presentation ends at the hand, no segment is refused; a permit by another key is refused
before anything moves under it; no hand at all aborts keeping the object (a hand lost midway:
``test_retarget.py``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from services.robot_bridge.drivers.sim import panda_tcp_pose
from services.robot_bridge.present import FollowHand
from services.robot_bridge.retarget import RetargetConfig, presented_point_grip
from services.robot_bridge.tree import HandoverRun
from shared.signing import Signer
from tests.robot_bridge.conftest import FAST_TREE, Bench
from tests.robot_bridge.scripted import HELD, Q_PERSON, ScriptedPlanSource


def presented(bench: Bench) -> np.ndarray:
    return (panda_tcp_pose(bench.drivers.arm.state().q) @ np.append(presented_point_grip(HELD)[0], 1.0))[:3]


async def test_the_presentation_follows_a_moving_hand_to_its_end(bench_factory: Callable[..., Bench]) -> None:
    bench = bench_factory(reach_seed=3, appear_after_s=0.0, pull_after_s=0.3)
    person = bench.drivers.person
    ctx = bench.context(ScriptedPlanSource(follow=True))
    positions: list[np.ndarray] = []
    original = bench.drivers.person.pulling

    def pulling() -> bool:  # where the human area is when the person takes it
        pulled = original()
        if pulled:
            positions.append(presented(bench))
        return pulled

    bench.drivers.person.pulling = pulling  # type: ignore[method-assign]
    outcome = await HandoverRun(ctx).run()
    assert outcome == "succeeded", ctx.reason
    assert not bench.events_of("safety"), [e.message for e in bench.events_of("safety")]
    assert bench.motion.segments > 8  # the plan's four legs, then many servo segments and the retreat
    end = person.reach.second  # the hand's final target, after its late change of mind
    assert np.linalg.norm(positions[-1] - end) < 0.03, (positions[-1], end)
    assert np.allclose(bench.drivers.arm.state().q, Q_PERSON, atol=1e-6)  # retreated to where it turned


async def test_a_permit_signed_by_another_key_is_refused(bench: Bench) -> None:
    ctx = await bench.run(ScriptedPlanSource(follow=True, permit_signer=Signer.generate()))
    assert ctx.outcome == "aborted"
    assert "servo permit refused" in ctx.reason and "NOT_THE_PLANNER" in ctx.reason
    assert np.allclose(bench.drivers.arm.state().q, Q_PERSON)  # nothing moved after the turn
    assert bench.drivers.gripper.state().holding


async def test_no_hand_at_all_aborts_keeping_the_object(
        bench_factory: Callable[..., Bench]) -> None:
    bench = bench_factory(hand_world=None)
    source = ScriptedPlanSource(follow=True)
    ctx = bench.context(source, replace(FAST_TREE, handover_timeout_s=20.0))
    run = HandoverRun(ctx)
    follow = next(n for n in run.root.iterate() if isinstance(n, FollowHand))
    follow.config = RetargetConfig(find_timeout_s=0.5)
    assert await run.run() == "aborted"
    assert "no hand seen" in ctx.reason
    assert bench.drivers.gripper.state().holding
