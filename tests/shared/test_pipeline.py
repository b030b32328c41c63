"""The pipeline's pure parts (the held regions and the human area the planner keeps the hand off), its
stages' deadlines and failures, and its check that a trajectory was signed for its own request."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from shared.channels import rpc
from shared.pipeline import AREA_SOURCES, Pipeline, PipelineError, held_region_mask, planner_human_area, table_normal
from shared.robot import PANDA_READY_Q
from shared.wire.common import Region
from shared.wire.planner import PlanTrajectoryReply, Waypoint
from shared.wire.reasoner import LocaliseAnswer, PartLabel
from tests.helpers import replaying_planner
from tests.robot_bridge.scripted import PLANNER_SIGNER, Q_PREGRASP, min_jerk


class _Segment:
    """Six points in three regions of two points each."""

    points_world = np.zeros((6, 3), np.float32)
    principal_axis_world = np.array([1.0, 0.0, 0.0])
    table_plane_world: np.ndarray | None = None
    regions = [Region(index=i, centre_world=np.zeros(3), point_indices=np.array([2 * i, 2 * i + 1], np.int32),
                      axial_start_m=0.0, axial_end_m=0.1, width_m=0.0, thickness_m=0.0, off_axis_m=0.0,
                      point_fraction=1 / 3) for i in range(3)]


def test_held_regions_are_the_points_of_regions_labelled_with_a_held_part():
    answer = LocaliseAnswer(labels=[PartLabel(region_index=0, part="handle", confidence=0.9),
                                    PartLabel(region_index=1, part="handle", confidence=0.9),
                                    PartLabel(region_index=2, part="head", confidence=0.9)])
    assert held_region_mask(_Segment(), answer, ["handle"]).tolist() == [True] * 4 + [False] * 2
    assert held_region_mask(_Segment(), answer, ["handle", "head"]).all()
    assert not held_region_mask(_Segment(), answer, []).any()


def test_planner_area_is_the_union_with_held_regions_at_full_heat():
    heat = np.array([1.0, 0.7, 0.2, 0.0, 0.6], np.float32)
    area = np.array([True, True, False, False, True])
    held = np.array([False, True, True, True, False])
    fused_heat, fused_area = planner_human_area(heat, area, held)
    assert fused_area.tolist() == [True, True, True, True, True]
    # held regions weigh fully; elsewhere the transferred heat is kept
    assert fused_heat.tolist() == pytest.approx([1.0, 1.0, 1.0, 1.0, 0.6])
    assert fused_heat.dtype == np.float32
    # no held region: the transferred affordance unchanged
    same_heat, same_area = planner_human_area(heat, area, np.zeros(5, bool))
    assert same_area.tolist() == area.tolist() and same_heat.tolist() == pytest.approx(heat.tolist())


def test_planner_area_refuses_arrays_of_different_lengths():
    with pytest.raises(ValueError, match="differ"):
        planner_human_area(np.zeros(3), np.zeros(3, bool), np.zeros(4, bool))


def test_pipeline_refuses_an_unknown_area_source():
    assert AREA_SOURCES == ("transfer", "transfer+regions")
    with pytest.raises(ValueError, match="area_source"):
        Pipeline(None, area_source="regions")  # type: ignore[arg-type]


def test_the_transfer_is_told_the_tables_normal_when_perception_fitted_one():
    segment = _Segment()
    assert table_normal(segment) is None  # type: ignore[arg-type]
    segment.table_plane_world = np.array([0.0, 0.6, 0.8, -0.6])
    np.testing.assert_allclose(table_normal(segment), [0.0, 0.6, 0.8])  # type: ignore[arg-type]


async def test_both_surfaces_a_failure_of_the_second_stage_at_once_and_cancels_the_first():
    from shared.pipeline import PipelineError, _both

    cancelled = asyncio.Event()

    async def slow_first() -> None:
        try:
            await asyncio.sleep(60)
        except asyncio.CancelledError:
            cancelled.set()
            raise

    async def failing_second() -> None:
        await asyncio.sleep(0.01)
        raise PipelineError("task_reasoning", "UNAVAILABLE", "the reasoner is down")

    async with asyncio.timeout(20):  # waiting on the first stage first would take 60 s
        with pytest.raises(PipelineError) as err:
            await _both(slow_first(), failing_second())
    assert err.value.stage == "task_reasoning" and cancelled.is_set()


async def test_both_returns_both_results_in_order():
    from shared.pipeline import _both

    async def value(x: int, delay_s: float) -> int:
        await asyncio.sleep(delay_s)
        return x

    assert await _both(value(1, 0.02), value(2, 0.0)) == (1, 2)


class _SlowReasonerBus:
    """A bus double whose reasoner answers after ``delay_s`` (or times out first), recording the
    timeout each call was given."""

    robot = "r1"

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.timeouts: list[float] = []

    async def call(self, channel, request, *, timeout_s=None):

        from shared.bus import RpcTimeout

        self.timeouts.append(timeout_s)
        if self.delay_s > timeout_s:
            await asyncio.sleep(timeout_s)
            raise RpcTimeout(f"{channel.method}: no reply within {timeout_s:g} s")
        await asyncio.sleep(self.delay_s)
        return "answer"


async def test_the_three_reasoner_stages_share_one_deadline_budget():
    import time

    from shared.channels import LOCALISE, MATCH, TASK
    from shared.pipeline import PipelineError
    from shared.wire.reasoner import TaskRequest

    bus = _SlowReasonerBus(delay_s=0.3)
    pipeline = Pipeline(bus, reasoner_budget_s=0.5)  # type: ignore[arg-type]
    request, timings = TaskRequest(object_name="mug", task_text="drink"), {}
    deadline = time.monotonic() + pipeline.reasoner_budget_s
    assert await pipeline._call("task_reasoning", TASK, request, timings, deadline) == "answer"
    with pytest.raises(PipelineError) as err:  # only ~0.2 s of the budget is left for the next stage
        await pipeline._call("part_matching", MATCH, request, timings, deadline)
    assert err.value.code == "DEADLINE_EXCEEDED"
    assert bus.timeouts[0] == pytest.approx(0.5, abs=0.05) and bus.timeouts[1] < 0.25
    with pytest.raises(PipelineError, match="budget"):  # spent: the stage is not even asked
        await pipeline._call("part_localisation", LOCALISE, request, timings, deadline)
    assert len(bus.timeouts) == 2


def test_the_reasoner_budget_defaults_to_the_task_channels_timeout():

    assert Pipeline(None).reasoner_budget_s == rpc("llm-reasoner", "task").timeout_s  # type: ignore[arg-type]


async def test_a_planner_signed_trajectory_answering_another_request_is_refused(router_endpoint):
    """The planner binds each trajectory's signature to the id of the request it answers; an answer
    recorded for one request and replayed to another (anyone may ask the planner and may answer on
    its key) is ``PERMISSION_DENIED`` before the bridge sees it."""

    async def plan(request, ctx):  # honest: signed as the answer to this request
        traj = PLANNER_SIGNER.signed(min_jerk(PANDA_READY_Q, Q_PREGRASP, signer=None),
                                     valid_for_s=30.0, request_id=ctx.meta.id)
        return PlanTrajectoryReply(trajectory=traj, waypoint_labels=["w"], waypoint_t_s=np.zeros(1),
                                   waypoint_q=np.zeros((1, 7)))

    async with replaying_planner(router_endpoint, "plan_trajectory", plan) as pipeline:
        waypoints = [Waypoint(label="w", q=Q_PREGRASP)]
        first, _, _ = await pipeline.trajectory(PANDA_READY_Q, waypoints, label="w")
        assert first.trajectory.signature.request_id
        with pytest.raises(PipelineError) as err:
            await pipeline.trajectory(PANDA_READY_Q, waypoints, label="w")
        assert err.value.code == "PERMISSION_DENIED" and "answer to request" in err.value.message


class _ByShapeBus:
    """Retrieval offers ``ranked``; the real offline reasoner matches; the transfer marks the whole
    cloud as held for the exemplars in ``covering`` (half of it otherwise); the planner finds a grasp
    that leaves the area free exactly when some point is not in it. Records the exemplars transferred."""

    robot = "r1"

    def __init__(self, ranked, covering: set[str]) -> None:
        from database.knowledge import load_knowledge

        self.table = load_knowledge()[0]
        self.ranked, self.covering, self.transferred = ranked, covering, []

    async def call(self, channel, request, *, timeout_s=None):
        from types import SimpleNamespace

        from services.llm_reasoner.providers.offline import match_exemplar
        from shared.wire.reasoner import MatchReply
        from shared.wire.transfer import RetrieveReply

        n = len(_ByShapeSegment.points_world)
        if channel.method == "retrieve":
            return RetrieveReply(ranked=self.ranked[:request.top_k], confidence=0.5, signature="test")
        if channel.method == "match":
            return MatchReply(**match_exemplar(self.table, request).model_dump(), provider="offline")
        if channel.method == "transfer":
            self.transferred.append(request.exemplar_id)
            area = np.ones(n, bool) if request.exemplar_id in self.covering else np.arange(n) < n // 2
            return SimpleNamespace(human_heat=area.astype(np.float32), human_area=area)
        assert channel.method == "plan_grasp"
        return SimpleNamespace(task_compliant=not request.human_area.all(), width_m=np.array([0.03]))


class _ByShapeSegment:
    points_world = np.random.default_rng(0).random((40, 3)).astype(np.float32)
    normals_world = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (40, 1))
    camera_position_world = np.array([0.0, 0.0, 1.0])
    table_plane_world = None


def _retrieved(exemplar_id: str, parts: list[str], similarity: float):
    from shared.wire.transfer import RetrievedExemplar

    return RetrievedExemplar(exemplar_id=exemplar_id, object_class=exemplar_id.split("-")[0], part_names=parts,
                             human_parts=["handle"], similarity=similarity)


async def test_by_shape_tries_the_reasoners_next_exemplar_while_the_area_leaves_no_free_grasp():
    import time

    from shared.pipeline import BY_SHAPE_TRIES, HandoverSpot

    ranked = [_retrieved("spoon-stir", ["handle", "bowl"], 0.6), _retrieved("hammer-hammer", ["handle", "head"], 0.5),
              _retrieved("fork-eat", ["handle", "tines"], 0.4), _retrieved("ladle-serve", ["handle", "bowl"], 0.3)]
    bus = _ByShapeBus(ranked, covering={"hammer-hammer"})
    pipeline = Pipeline(bus)  # type: ignore[arg-type]
    # pounding: the hammer's head can do it (0.5 x 0.6 beats the spoon's 0.6 x 0.3), but its area covers it all
    _, match, _, choice, (_, area), grasp = await pipeline._by_shape(
        _ByShapeSegment(), "meat tenderiser", "pound the steak flat", HandoverSpot(), {}, time.monotonic() + 10)
    assert bus.transferred == ["hammer-hammer", "spoon-stir"]
    assert match.exemplar_id == "spoon-stir" and grasp.task_compliant and not area.all()
    assert choice["no_free_grasp_with"] == ["hammer-hammer"] and choice["how"] == "by_shape"
    # every area covering everything: the tries end, the last compromise is kept
    bus = _ByShapeBus(ranked, covering={r.exemplar_id for r in ranked})
    *_, grasp = await Pipeline(bus)._by_shape(  # type: ignore[arg-type]
        _ByShapeSegment(), "meat tenderiser", "pound the steak flat", HandoverSpot(), {}, time.monotonic() + 10)
    assert len(bus.transferred) == BY_SHAPE_TRIES < len(ranked) and not grasp.task_compliant
