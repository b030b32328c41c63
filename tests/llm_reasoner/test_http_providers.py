"""The openai and ollama providers against a real HTTP server on 127.0.0.1 speaking their APIs:
scripted answers, malformed JSON, 429 with Retry-After, 5xx, stalls past the deadline; retries,
repair, fallback, cache, audit and the coded errors."""

from __future__ import annotations

import base64
import json
import time
from collections.abc import AsyncIterator, Callable

import pytest

from services.llm_reasoner.audit import read_audit
from services.llm_reasoner.providers import ProviderError
from services.llm_reasoner.reasoner import Reasoner
from services.llm_reasoner.settings import ReasonerSettings
from shared.errors import ErrorCode
from shared.wire.reasoner import LocaliseRequest, MatchRequest, TaskRequest
from tests.helpers import free_port
from tests.llm_reasoner.conftest import LIBRARY, PROFILES, profile_regions
from tests.llm_reasoner.fake_llm import FakeLLMServer, Scripted, answer_for

PROVIDERS = ["openai", "ollama"]
TASK = TaskRequest(object_name="screwdriver", task_text="hammer a nail")
TASK_ANSWER = {"object_class": "screwdriver", "how_task_is_done": "Grip the shaft and strike with the handle.",
               "human_parts": ["shaft"], "free_parts": ["handle"], "rationale": "The handle is the blunt end.",
               "confidence": 0.8, "task_function": "strike"}
MakeReasoner = Callable[..., Reasoner]


@pytest.fixture
async def make_reasoner(fake_llm: FakeLLMServer, tmp_path) -> AsyncIterator[MakeReasoner]:
    made: list[Reasoner] = []

    def make(provider: str, **overrides) -> Reasoner:
        values = dict(provider=provider, base_url=fake_llm.base_url(provider), model="test-model",
                      api_key="sk-test", timeout_s=3.0, backoff_s=0.01, max_backoff_s=0.05,
                      audit_log=str(tmp_path / "audit.jsonl"))
        values.update(overrides)
        reasoner = Reasoner.from_settings(ReasonerSettings(**values))
        made.append(reasoner)
        return reasoner

    yield make
    for reasoner in made:
        await reasoner.aclose()


def messages_of(body: dict) -> list[dict]:
    return body["messages"]


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_scripted_answer_speaks_the_api(provider, fake_llm, make_reasoner, tmp_path):
    fake_llm.push(answer_for(provider, TASK_ANSWER, prompt_tokens=321, completion_tokens=54))
    reply = await make_reasoner(provider).task(TASK)
    assert (reply.human_parts, reply.free_parts) == (["shaft"], ["handle"])
    assert (reply.provider, reply.model, reply.prompt_version) == (provider, "test-model", "v1")
    assert not reply.fallback_used and not reply.cached
    (req,) = fake_llm.received
    body = req.body
    assert body["model"] == "test-model"
    assert [m["role"] for m in messages_of(body)] == ["system", "user"]
    assert "screwdriver" in messages_of(body)[1]["content"] and "hammer a nail" in messages_of(body)[1]["content"]
    if provider == "openai":
        assert req.path == "/v1/chat/completions"
        assert req.headers["authorization"] == "Bearer sk-test"
        fmt = body["response_format"]
        assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
        schema = fmt["json_schema"]["schema"]
    else:
        assert req.path == "/api/chat"
        assert body["stream"] is False
        schema = body["format"]
    assert schema["additionalProperties"] is False
    assert set(schema["required"]) == set(TASK_ANSWER)
    (record,) = read_audit(tmp_path / "audit.jsonl")
    assert record["usage"] == {"prompt_tokens": 321, "completion_tokens": 54}
    assert record["latency_ms"] > 0 and record["attempts"] == 1
    assert record["answer"]["human_parts"] == ["shaft"]
    assert record["transcript"][-1]["role"] == "assistant"


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_malformed_json_gets_one_repair_round(provider, fake_llm, make_reasoner, tmp_path):
    fake_llm.push(answer_for(provider, '{"object_class": "screwdriver", "human_parts": ["sha'),
                  answer_for(provider, "Sure! ```json\n" + json.dumps(TASK_ANSWER) + "\n```"))
    reply = await make_reasoner(provider).task(TASK)
    assert reply.human_parts == ["shaft"]
    assert len(fake_llm.received) == 2
    repair = messages_of(fake_llm.received[1].body)
    assert repair[-2]["role"] == "assistant" and repair[-1]["role"] == "user"
    assert "not valid JSON" in repair[-1]["content"]
    (record,) = read_audit(tmp_path / "audit.jsonl")
    assert record["usage"]["prompt_tokens"] == 240 and record["attempts"] == 2


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_schema_violation_is_fed_back(provider, fake_llm, make_reasoner):
    bad = {**TASK_ANSWER, "confidence": 7}
    fake_llm.push(answer_for(provider, bad), answer_for(provider, TASK_ANSWER))
    await make_reasoner(provider).task(TASK)
    assert "confidence" in messages_of(fake_llm.received[1].body)[-1]["content"]


async def test_answer_checked_against_the_request(fake_llm, make_reasoner):
    regions, length = profile_regions(PROFILES["hammer"][0])
    request = LocaliseRequest(object_name="hammer", regions=regions, object_length_m=length,
                              known_part_names=["handle", "head"])
    wrong = {"labels": [{"region_index": i, "part": "handle", "confidence": 0.9} for i in range(3)]}
    right = {"labels": [{"region_index": i, "part": "handle" if i < 7 else "head", "confidence": 0.9}
                        for i in range(8)]}
    fake_llm.push(answer_for("openai", wrong), answer_for("openai", right))
    reply = await make_reasoner("openai").localise(request)
    assert "exactly once" in messages_of(fake_llm.received[1].body)[-1]["content"]
    assert [lab.part for lab in reply.labels] == ["handle"] * 7 + ["head"]
    assert set(reply.part_centres) == {"handle", "head"}
    assert reply.part_centres["head"] == pytest.approx(regions[7].centre_world)
    # the regions reach the model by their descriptors
    prompt = messages_of(fake_llm.received[0].body)[1]["content"]
    assert '"width_m": 0.11' in prompt and "handle, head" in prompt


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_still_invalid_after_repair_is_a_coded_error(provider, fake_llm, make_reasoner, tmp_path):
    fake_llm.push(answer_for(provider, "not json"), answer_for(provider, "still not json"))
    with pytest.raises(ProviderError) as err:
        await make_reasoner(provider).task(TASK)
    assert err.value.code == ErrorCode.LLM_BAD_ANSWER
    assert len(fake_llm.received) == 2
    (record,) = read_audit(tmp_path / "audit.jsonl")
    assert record["error"]["code"] == ErrorCode.LLM_BAD_ANSWER
    assert [m["content"] for m in record["transcript"] if m["role"] == "assistant"] == ["not json", "still not json"]


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_still_invalid_falls_back_to_offline_when_configured(provider, fake_llm, make_reasoner, tmp_path):
    fake_llm.push(answer_for(provider, "not json"), answer_for(provider, "{}"))
    reply = await make_reasoner(provider, fallback="offline").task(TASK)
    assert reply.fallback_used and reply.fallback_reason == ErrorCode.LLM_BAD_ANSWER
    assert reply.provider == "offline"
    assert (reply.human_parts, reply.free_parts) == (["shaft"], ["handle"])
    records = read_audit(tmp_path / "audit.jsonl")
    assert [r["provider"] for r in records] == [provider, "offline"]
    assert records[1]["fallback_used"] is True


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_429_honours_retry_after(provider, fake_llm, make_reasoner):
    fake_llm.push(Scripted(429, {"error": {"message": "slow down"}}, headers={"Retry-After": "0.4"}),
                  answer_for(provider, TASK_ANSWER))
    t0 = time.monotonic()
    reply = await make_reasoner(provider).task(TASK)
    assert time.monotonic() - t0 >= 0.4
    assert reply.human_parts == ["shaft"] and len(fake_llm.received) == 2


async def test_retry_after_past_the_deadline_gives_up_at_once(fake_llm, make_reasoner):
    fake_llm.push(Scripted(429, {"error": {"message": "quota"}}, headers={"Retry-After": "30"}))
    t0 = time.monotonic()
    with pytest.raises(ProviderError) as err:
        await make_reasoner("openai", timeout_s=2.0).task(TASK)
    assert err.value.code == ErrorCode.RESOURCE_EXHAUSTED
    assert time.monotonic() - t0 < 1.0
    assert err.value.details["retry_after_s"] == pytest.approx(30)
    assert len(fake_llm.received) == 1


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_5xx_is_retried_then_a_coded_error(provider, fake_llm, make_reasoner):
    fake_llm.push(*[Scripted(500, {"error": {"message": "boom"}})] * 2, Scripted(503, "unavailable"))
    with pytest.raises(ProviderError) as err:
        await make_reasoner(provider, max_retries=2).task(TASK)
    assert err.value.code == ErrorCode.UNAVAILABLE and err.value.retryable
    assert err.value.details["attempts"] == 3 and len(fake_llm.received) == 3


async def test_5xx_then_success(fake_llm, make_reasoner):
    fake_llm.push(Scripted(502, "bad gateway"), answer_for("ollama", TASK_ANSWER))
    reply = await make_reasoner("ollama").task(TASK)
    assert reply.human_parts == ["shaft"] and len(fake_llm.received) == 2


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_stalled_server_trips_the_deadline(provider, fake_llm, make_reasoner):
    fake_llm.push(Scripted(delay_s=10.0, body={}))
    t0 = time.monotonic()
    with pytest.raises(ProviderError) as err:
        await make_reasoner(provider, timeout_s=0.6).task(TASK)
    elapsed = time.monotonic() - t0
    assert err.value.code == ErrorCode.DEADLINE_EXCEEDED
    assert 0.5 <= elapsed < 2.0


async def test_stalled_server_falls_back_within_the_deadline(fake_llm, make_reasoner):
    fake_llm.push(Scripted(delay_s=10.0, body={}))
    t0 = time.monotonic()
    reply = await make_reasoner("ollama", timeout_s=0.6, fallback="offline").task(
        TaskRequest(object_name="spoon", task_text="stir"))
    assert time.monotonic() - t0 < 2.0
    assert reply.fallback_used and reply.fallback_reason == ErrorCode.DEADLINE_EXCEEDED
    assert reply.human_parts == ["handle"]


async def test_rpc_deadline_shortens_the_llm_deadline(fake_llm, make_reasoner):
    fake_llm.push(Scripted(delay_s=10.0, body={}))
    t0 = time.monotonic()
    with pytest.raises(ProviderError) as err:
        await make_reasoner("openai", timeout_s=30.0).task(TASK, remaining_s=0.8)
    assert err.value.code == ErrorCode.DEADLINE_EXCEEDED
    assert time.monotonic() - t0 < 1.5


@pytest.mark.parametrize(("status", "code"), [(401, ErrorCode.PERMISSION_DENIED), (404, ErrorCode.FAILED_PRECONDITION)])
async def test_client_errors_are_not_retried(status, code, fake_llm, make_reasoner):
    fake_llm.push(Scripted(status, {"error": {"message": "no"}}))
    with pytest.raises(ProviderError) as err:
        await make_reasoner("openai").task(TASK)
    assert err.value.code == code and not err.value.retryable
    assert len(fake_llm.received) == 1


async def test_server_that_refuses_json_schema_gets_json_mode(fake_llm, make_reasoner):
    fake_llm.push(Scripted(400, {"error": {"message": "response_format json_schema is not supported"}}),
                  answer_for("openai", TASK_ANSWER))
    reasoner = make_reasoner("openai")
    reply = await reasoner.task(TASK)
    assert reply.human_parts == ["shaft"]
    assert fake_llm.received[1].body["response_format"] == {"type": "json_object"}
    assert "JSON schema" in messages_of(fake_llm.received[1].body)[1]["content"]


async def test_unreadable_http_body_is_unavailable(fake_llm, make_reasoner):
    fake_llm.push(Scripted(200, "<html>proxy error</html>"))
    with pytest.raises(ProviderError) as err:
        await make_reasoner("openai").task(TASK)
    assert err.value.code == ErrorCode.UNAVAILABLE


async def test_nobody_listening_is_unavailable(make_reasoner):
    reasoner = make_reasoner("ollama", base_url=f"http://127.0.0.1:{free_port()}", max_retries=1)
    with pytest.raises(ProviderError) as err:
        await reasoner.task(TASK)
    assert err.value.code == ErrorCode.UNAVAILABLE
    assert "ConnectError" in err.value.message


async def test_truncated_answer_is_repaired(fake_llm, make_reasoner):
    fake_llm.push(answer_for("openai", '{"object_class": "scr', finish_reason="length"),
                  answer_for("openai", TASK_ANSWER))
    await make_reasoner("openai").task(TASK)
    assert "token limit" in messages_of(fake_llm.received[1].body)[-1]["content"]


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_answers_are_cached_by_provider_model_prompt_and_inputs(provider, fake_llm, make_reasoner, tmp_path):
    cache_dir = tmp_path / "cache"
    fake_llm.push(answer_for(provider, TASK_ANSWER), answer_for(provider, TASK_ANSWER),
                  answer_for(provider, TASK_ANSWER))
    first = make_reasoner(provider, cache_dir=str(cache_dir))
    assert not (await first.task(TASK)).cached
    assert (await first.task(TASK)).cached
    assert (await make_reasoner(provider, cache_dir=str(cache_dir)).task(TASK)).cached  # from disk
    assert len(fake_llm.received) == 1
    await first.task(TaskRequest(object_name="screwdriver", task_text="drive a screw"))
    await make_reasoner(provider, cache_dir=str(cache_dir), model="other-model").task(TASK)
    assert len(fake_llm.received) == 3


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_match_over_http_is_validated_against_the_library(provider, fake_llm, make_reasoner):
    request = MatchRequest(object_name="screwdriver", task_text="hammer a nail", query_parts=["handle", "shaft"],
                           exemplars=LIBRARY)
    invented = {"exemplar_id": "anvil-forge", "part_mapping": [], "alignment_parts": [],
                "human_parts_on_exemplar": [], "confidence": 0.9, "rationale": "."}
    pairs = [{"query_part": "shaft", "exemplar_part": "handle"}, {"query_part": "handle", "exemplar_part": "head"}]
    good = {"exemplar_id": "hammer-hammer", "part_mapping": pairs, "alignment_parts": pairs,
            "human_parts_on_exemplar": ["handle"], "confidence": 0.8, "rationale": "Held like a hammer."}
    fake_llm.push(answer_for(provider, invented), answer_for(provider, good))
    reply = await make_reasoner(provider).match(request)
    assert reply.exemplar_id == "hammer-hammer"
    assert [(p.query_part, p.exemplar_part) for p in reply.alignment_parts] == [("shaft", "handle"),
                                                                                 ("handle", "head")]
    assert "anvil-forge" in messages_of(fake_llm.received[1].body)[-1]["content"]
    assert "hammer-hammer" in messages_of(fake_llm.received[0].body)[1]["content"]


@pytest.mark.parametrize("provider", PROVIDERS)
async def test_vision_sends_the_crops(provider, fake_llm, make_reasoner):
    regions, length = profile_regions(PROFILES["spoon"][0])
    png = b"\x89PNG\r\n\x1a\nfake-crop"
    regions = [r.model_copy(update={"crop_png": png}) for r in regions]
    labels = {"labels": [{"region_index": r.index, "part": "handle", "confidence": 0.5} for r in regions]}
    fake_llm.push(answer_for(provider, labels))
    await make_reasoner(provider, vision=True).localise(
        LocaliseRequest(object_name="spoon", regions=regions, object_length_m=length))
    user = messages_of(fake_llm.received[0].body)[-1]
    encoded = base64.b64encode(png).decode()
    if provider == "openai":
        images = [p for p in user["content"] if p["type"] == "image_url"]
        assert len(images) == len(regions) and images[0]["image_url"]["url"] == f"data:image/png;base64,{encoded}"
    else:
        assert user["images"] == [encoded] * len(regions)


async def test_a_stale_cache_entry_is_a_miss(fake_llm, make_reasoner, tmp_path):
    cache_dir = tmp_path / "cache"
    fake_llm.push(answer_for("openai", TASK_ANSWER), answer_for("openai", TASK_ANSWER))
    await make_reasoner("openai", cache_dir=str(cache_dir)).task(TASK)
    (entry,) = cache_dir.glob("*.json")
    entry.write_text(json.dumps({"object_class": "screwdriver"}))  # an older, incomplete answer
    reply = await make_reasoner("openai", cache_dir=str(cache_dir)).task(TASK)
    assert not reply.cached and len(fake_llm.received) == 2


async def test_an_unwritable_audit_log_never_fails_a_call(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    reasoner = Reasoner.from_settings(ReasonerSettings(audit_log=str(blocker / "sub" / "audit.jsonl")))
    reply = await reasoner.task(TaskRequest(object_name="mug", task_text="drink"))
    assert reply.human_parts == ["handle"] and reasoner.audit.failed
    await reasoner.aclose()
