"""The llm-reasoner service end to end over a real zenoh router: the three RPCs, coded errors."""

from __future__ import annotations

import pytest

from services.llm_reasoner.service import ReasonerService
from services.llm_reasoner.settings import ReasonerSettings
from shared.bus import Bus, RemoteError
from shared.channels import health, rpc
from shared.errors import ErrorCode
from shared.wire.common import HealthRequest
from shared.wire.reasoner import LocaliseRequest, MatchRequest, TaskRequest
from tests.helpers import client_settings, peer_settings, running, spawn, stop_process, wait_healthy
from tests.llm_reasoner.conftest import LIBRARY, PROFILES, profile_regions
from tests.llm_reasoner.fake_llm import Scripted

TASK, LOCALISE, MATCH = (rpc("llm-reasoner", m) for m in ("task", "localise", "match"))


async def test_three_rpcs_over_the_bus(router_endpoint, tmp_path):
    settings = ReasonerSettings(audit_log=str(tmp_path / "audit.jsonl"))
    async with (running(ReasonerService, peer_settings(router_endpoint), settings),
                await Bus.open(client_settings(router_endpoint), "test") as bus):
        await wait_healthy(bus, "llm-reasoner")
        task = await bus.call(TASK, TaskRequest(object_name="screwdriver", task_text="hammer a nail"))
        assert (task.human_parts, task.free_parts, task.provider) == (["shaft"], ["handle"], "offline")

        regions, length = profile_regions(PROFILES["screwdriver"][0], reverse=True)
        loc = await bus.call(LOCALISE, LocaliseRequest(object_name="screwdriver", task_text="hammer a nail",
                                                       regions=regions, object_length_m=length))
        assert [lab.part for lab in loc.labels] == ["shaft"] * 4 + ["handle"] * 4
        assert set(loc.part_centres) == {"handle", "shaft"}
        assert loc.part_centres["handle"][0] > loc.part_centres["shaft"][0]  # the handle lies at +x here

        match = await bus.call(MATCH, MatchRequest(object_name="screwdriver", task_text="hammer a nail",
                                                   query_parts=sorted(loc.part_centres), exemplars=LIBRARY))
        assert match.exemplar_id == "hammer-hammer"
        assert [(p.query_part, p.exemplar_part) for p in match.alignment_parts] == [("shaft", "handle"),
                                                                                     ("handle", "head")]
        unknown = await bus.call(TASK, TaskRequest(object_name="flux capacitor", task_text="stir"))
        assert unknown.object_class is None and unknown.human_parts == [] and unknown.confidence <= 0.1

        again = await bus.call(TASK, TaskRequest(object_name="screwdriver", task_text="hammer a nail"))
        assert again.cached
        status = await bus.call(health("llm-reasoner"), HealthRequest())
        assert status.details["provider"] == "offline" and int(status.details["cached_answers"]) >= 4


async def test_provider_failures_travel_as_coded_errors(router_endpoint, fake_llm, tmp_path):
    settings = ReasonerSettings(provider="ollama", base_url=fake_llm.base_url("ollama"), timeout_s=2.0,
                                max_retries=1, backoff_s=0.01, audit_log="off")
    fake_llm.push(Scripted(500, "boom"), Scripted(500, "boom"))
    async with (running(ReasonerService, peer_settings(router_endpoint), settings),
                await Bus.open(client_settings(router_endpoint), "test") as bus):
        await wait_healthy(bus, "llm-reasoner")
        with pytest.raises(RemoteError) as err:
            await bus.call(TASK, TaskRequest(object_name="spoon", task_text="stir"))
        assert err.value.code == ErrorCode.UNAVAILABLE and err.value.retryable
        assert err.value.details["status"] == 500 and err.value.details["attempts"] == 2
        # the caller's deadline bounds the LLM call: the service answers in time with a coded error
        fake_llm.push(Scripted(delay_s=10.0, body={}))
        with pytest.raises(RemoteError) as err:
            await bus.call(TASK, TaskRequest(object_name="spoon", task_text="stir"), timeout_s=1.0)
        assert err.value.code == ErrorCode.DEADLINE_EXCEEDED and "no valid answer" in err.value.message


async def test_fallback_answers_travel_flagged(router_endpoint, fake_llm):
    settings = ReasonerSettings(provider="openai", base_url=fake_llm.base_url("openai"), max_retries=0,
                                fallback="offline", audit_log="off")
    fake_llm.push(Scripted(503, "overloaded"))
    async with (running(ReasonerService, peer_settings(router_endpoint), settings),
                await Bus.open(client_settings(router_endpoint), "test") as bus):
        await wait_healthy(bus, "llm-reasoner")
        reply = await bus.call(TASK, TaskRequest(object_name="knife", task_text="cut the bread"))
        assert reply.fallback_used and reply.fallback_reason == ErrorCode.UNAVAILABLE
        assert (reply.provider, reply.human_parts) == ("offline", ["handle"])
        status = await bus.call(health("llm-reasoner"), HealthRequest())
        assert status.details["provider"] == "openai" and status.details["fallback"] == "offline"


async def test_service_runs_as_its_own_process(router_endpoint):
    proc = spawn("services.llm_reasoner", peer_settings(router_endpoint),
                 env={"AFT_LLM_AUDIT_LOG": "off", "AFT_LLM_PROVIDER": "offline"})
    try:
        async with await Bus.open(client_settings(router_endpoint), "test") as bus:
            await wait_healthy(bus, "llm-reasoner")
            reply = await bus.call(TASK, TaskRequest(object_name="mug", task_text="drink"))
            assert reply.human_parts == ["handle"]
    finally:
        assert stop_process(proc) == 0
