"""The kernel's in-process bus: it keeps the real bus's deadlines, refuses what the real codec
refuses, and the pipeline runs on it over the real services."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest

from shared.bus import BadReply, Bus, NoResponder, RemoteError, RemoteTimeout, RpcTimeout, ServiceError
from shared.channels import BENCH_ECHO, PLAN_TRAJECTORY
from shared.errors import ErrorCode
from shared.messages import CodecError, decode, encode
from shared.testing import InProcessBus
from shared.wire.common import Echo
from shared.wire.planner import PlanTrajectoryRequest, Waypoint


class _Echo:
    """``bench/echo`` answered after ``delay_s``; ``reply`` (if set) instead of the request."""

    name = "bench"

    def __init__(self, delay_s: float = 0.0, reply: Any = None) -> None:
        self.delay_s = delay_s
        self.reply = reply
        self.cancelled = asyncio.Event()
        self.seen: list[Any] = []

    def handlers(self) -> dict[str, Any]:
        async def echo(request: Echo, ctx: Any) -> Echo:
            self.seen.append((request, ctx.meta))
            try:
                await asyncio.sleep(self.delay_s)
            except asyncio.CancelledError:
                self.cancelled.set()
                raise
            return request if self.reply is None else self.reply

        return {"echo": echo}


@pytest.mark.parametrize("wire", [True, False])
async def test_a_handler_past_the_deadline_is_cancelled_and_the_caller_times_out(wire: bool) -> None:
    echo = _Echo(delay_s=60.0)
    bus = InProcessBus({"bench": echo}, wire=wire)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(RpcTimeout) as err:
        await bus.call(BENCH_ECHO, Echo(data=b"x"), timeout_s=0.05)
    assert loop.time() - t0 < 10.0  # the 0.05 s deadline, not the handler's 60 s (generous for a loaded host)
    assert isinstance(err.value, RemoteTimeout) and err.value.code == ErrorCode.DEADLINE_EXCEEDED
    assert err.value.retryable and echo.cancelled.is_set()
    remaining_s = echo.seen[0][1].remaining_s()  # the handler was told the caller's deadline
    assert remaining_s is not None and remaining_s < 0.05
    with pytest.raises(RpcTimeout):  # a deadline already spent: the handler is not even asked
        await bus.call(BENCH_ECHO, Echo(data=b"x"), timeout_s=0.0)
    assert len(echo.seen) == 1


async def test_a_request_the_codec_refuses_is_refused_with_the_codecs_code() -> None:
    # NaN in a finite array: the model was built without validation, as a buggy client would
    bad = PlanTrajectoryRequest.model_construct(q_start=np.full(7, np.nan), waypoints=[Waypoint(label="x")],
                                                label="", gripper_width_m=None)
    with pytest.raises(CodecError) as codec:  # what the real codec says on the receiving side
        decode(encode(bad), PlanTrajectoryRequest)
    served: list[Any] = []

    class Planner:
        name = "grasp-planner"

        def handlers(self) -> dict[str, Any]:
            async def plan_trajectory(request: Any, ctx: Any) -> Any:
                served.append(request)
                raise AssertionError("not reached")

            return {"plan_trajectory": plan_trajectory}

    with pytest.raises(RemoteError) as err:
        await InProcessBus({"grasp-planner": Planner()}).call(PLAN_TRAJECTORY, bad)
    assert err.value.code == codec.value.code == ErrorCode.INVALID_ARGUMENT and "q_start" in err.value.message
    assert not served
    with pytest.raises(RemoteError) as big:  # over the channel's request limit
        await InProcessBus({"bench": _Echo()}).call(BENCH_ECHO, Echo(data=bytes(BENCH_ECHO.max_request_bytes)))
    assert big.value.code == ErrorCode.PAYLOAD_TOO_LARGE
    with pytest.raises(RemoteError):  # without the codec the handler is reached (and fails here)
        await InProcessBus({"grasp-planner": Planner()}, wire=False).call(PLAN_TRAJECTORY, bad)
    assert len(served) == 1


async def test_a_reply_the_codec_refuses_is_a_bad_reply_and_coded_errors_keep_their_fields() -> None:
    nan_reply = Echo.model_construct(data=b"", values=np.array([np.nan], np.float32))
    with pytest.raises(BadReply):
        await InProcessBus({"bench": _Echo(reply=nan_reply)}).call(BENCH_ECHO, Echo(data=b"x"))

    class Failing:
        name = "bench"

        def handlers(self) -> dict[str, Any]:
            async def echo(request: Any, ctx: Any) -> Any:
                raise ServiceError(ErrorCode.UNKNOWN_PART, "no part spout", {"parts": ["handle"]})

            return {"echo": echo}

    with pytest.raises(RemoteError) as err:
        await InProcessBus({"bench": Failing()}).call(BENCH_ECHO, Echo(data=b"x"))
    assert (err.value.code, err.value.message, err.value.details) == ("UNKNOWN_PART", "no part spout",
                                                                      {"parts": ["handle"]})
    with pytest.raises(NoResponder):
        await InProcessBus({}).call(BENCH_ECHO, Echo(data=b"x"))


@contextlib.asynccontextmanager
async def _services() -> AsyncIterator[dict[str, Any]]:
    """The four pipeline services in this process, set up as their processes are but not warmed up
    (the transfer with the hammer exemplar alone)."""
    from services.grasp_planner.service import GraspPlannerService
    from services.llm_reasoner.service import ReasonerService
    from services.llm_reasoner.settings import ReasonerSettings
    from services.perception.service import PerceptionService
    from services.transfer.service import TransferService, TransferSettings
    from shared.settings import BusSettings, load_settings

    local = BusSettings(mode="peer", connect=[], listen=[])
    transfer = load_settings(TransferSettings, exemplars=["hammer-hammer"])  # the one the scene needs: fast setup
    services = {"perception": PerceptionService(local),
                "llm-reasoner": ReasonerService(local, ReasonerSettings(provider="offline", audit_log="off")),
                "transfer": TransferService(local, transfer), "grasp-planner": GraspPlannerService(local)}
    started = []
    async with await Bus.open(local, "test-inproc") as private:  # for what the services' setup declares
        try:
            for svc in services.values():
                svc.bus = private
                await svc.setup()
                started.append(svc)
            yield services
        finally:
            for svc in reversed(started):
                await svc.teardown()


@pytest.mark.slow  # four real services set up in this process (35-67 s under load 13-18 on 2 cores)
async def test_the_pipeline_plans_on_the_in_process_bus_through_the_codec() -> None:
    from cli.demo import ground_truth_check
    from database.scenes import bundled_scene
    from shared.pipeline import Pipeline
    from shared.scene import load_scene, scene_to_frame

    path, target, task = bundled_scene("hammer_table")
    scene = load_scene(path)
    async with _services() as services:
        bus = InProcessBus(services)
        result = await Pipeline(bus).plan(scene_to_frame(scene), target, task)
        assert result.task.human_parts == ["handle"]
        ok, why = ground_truth_check(scene, result, target, "handle")
        assert ok, why
        assert not result.segment.points_world.flags.writeable  # decoded from the wire, as behind a real bus
