"""The ``openai`` provider against a real server process that behaves like llama.cpp's and vLLM's
(``tests/llm_reasoner/openai_server.py``): structured outputs where the server has them, one retry in
JSON mode where it answers the format with an error, streaming off; and an answer that names a part
the object does not have gets one repair round, then ``LLM_BAD_ANSWER`` or the flagged fallback."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path

import pytest

from services.llm_reasoner.providers import ProviderError
from services.llm_reasoner.reasoner import Reasoner
from services.llm_reasoner.settings import ReasonerSettings
from shared.errors import ErrorCode
from shared.wire.reasoner import TaskRequest
from tests.helpers import REPO, stop_process

TASK = TaskRequest(object_name="screwdriver", task_text="hammer a nail")
GOOD = {"object_class": "screwdriver", "how_task_is_done": "Grip the shaft and strike with the handle.",
        "human_parts": ["shaft"], "free_parts": ["handle"], "rationale": "The handle is the blunt end.",
        "confidence": 0.8, "task_function": "strike"}
#: Well-formed, schema-valid and confident, but the screwdriver has no such part.
FLUX = {**GOOD, "human_parts": ["flux capacitor"], "confidence": 0.9}
REPAIR = "Your answer could not be used"
Serve = Callable[[str, list[tuple[str, dict]]], tuple[str, Path]]


@pytest.fixture
def serve(tmp_path) -> Iterator[Serve]:
    """``serve(flavour, [(marker, answer), ...]) -> (base_url, request log)``: a server process on a
    free port of 127.0.0.1, stopped after the test."""
    procs: list[subprocess.Popen[str]] = []

    def start(flavour: str, answers: list[tuple[str, dict]]) -> tuple[str, Path]:
        n = len(procs)
        answers_file, log = tmp_path / f"answers{n}.json", tmp_path / f"requests{n}.jsonl"
        answers_file.write_text(json.dumps([[m, json.dumps(a)] for m, a in answers]))
        proc = subprocess.Popen([sys.executable, "-m", "tests.llm_reasoner.openai_server", "--flavour", flavour,
                                 "--answers", str(answers_file), "--log", str(log)],
                                cwd=REPO, stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("listening on "), line
        return f"http://127.0.0.1:{int(line.split()[-1])}/v1", log

    yield start
    for proc in procs:
        stop_process(proc, 5)


@pytest.fixture
async def make_reasoner(tmp_path) -> AsyncIterator[Callable[..., Reasoner]]:
    made: list[Reasoner] = []

    def make(base_url: str, **overrides) -> Reasoner:
        values = dict(provider="openai", base_url=base_url, model="replay", timeout_s=10.0, backoff_s=0.01,
                      max_backoff_s=0.05, audit_log="off", response_format="json_schema")
        made.append(Reasoner.from_settings(ReasonerSettings(**{**values, **overrides})))
        return made[-1]

    yield make
    for reasoner in made:
        await reasoner.aclose()


def requests_of(log: Path) -> list[dict]:
    return [json.loads(line)["body"] for line in log.read_text().splitlines()]


def last_user(body: dict) -> str:
    return [m["content"] for m in body["messages"] if m["role"] == "user"][-1]


async def test_vllm_takes_the_schema_in_one_request_without_streaming(serve, make_reasoner):
    url, log = serve("vllm", [("hammer a nail", GOOD)])
    reply = await make_reasoner(url).task(TASK)
    assert (reply.human_parts, reply.free_parts, reply.fallback_used) == (["shaft"], ["handle"], False)
    (body,) = requests_of(log)
    assert body["stream"] is False
    fmt = body["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    assert set(fmt["json_schema"]["schema"]["required"]) == set(GOOD)


async def test_llamacpp_500_naming_the_format_is_retried_once_in_json_mode(serve, make_reasoner):
    url, log = serve("llama.cpp", [("hammer a nail", GOOD), ("hammer a nail", GOOD)])
    reasoner = make_reasoner(url, max_retries=2)
    reply = await reasoner.task(TASK)
    assert reply.human_parts == ["shaft"]
    first, second = requests_of(log)  # the 500 is not retried as it is (max_retries would allow 2 more)
    assert first["response_format"]["type"] == "json_schema"
    assert second["response_format"] == {"type": "json_object"}
    assert "JSON schema" in last_user(second) and '"human_parts"' in last_user(second)
    assert first["stream"] is False and second["stream"] is False
    # the provider remembers: the next question goes out in JSON mode at once
    await reasoner.task(TaskRequest(object_name="screwdriver", task_text="hammer a nail into the wall"))
    assert [b["response_format"]["type"] for b in requests_of(log)] == ["json_schema", "json_object", "json_object"]


@pytest.mark.parametrize("flavour", ["vllm", "llama.cpp"])
async def test_a_held_part_the_object_lacks_gets_one_repair_round(flavour, serve, make_reasoner):
    url, log = serve(flavour, [("hammer a nail", FLUX), (REPAIR, GOOD)])
    reply = await make_reasoner(url).task(TASK)
    assert reply.human_parts == ["shaft"] and not reply.fallback_used
    repair = last_user(requests_of(log)[-1])
    assert "flux capacitor" in repair and "'handle', 'shaft'" in repair


async def test_a_held_part_still_lacking_after_repair_is_a_bad_answer(serve, make_reasoner):
    url, log = serve("vllm", [("hammer a nail", FLUX), (REPAIR, FLUX)])
    with pytest.raises(ProviderError) as err:
        await make_reasoner(url).task(TASK)
    assert err.value.code == ErrorCode.LLM_BAD_ANSWER and "flux capacitor" in err.value.message
    assert len(requests_of(log)) == 2


async def test_a_held_part_still_lacking_falls_back_flagged(serve, make_reasoner):
    url, _ = serve("llama.cpp", [("hammer a nail", FLUX), (REPAIR, FLUX)])
    reply = await make_reasoner(url, fallback="offline").task(TASK)
    assert reply.fallback_used and reply.fallback_reason == ErrorCode.LLM_BAD_ANSWER and reply.provider == "offline"
    assert "flux capacitor" not in reply.human_parts


async def test_an_object_the_reasoner_does_not_know_is_not_held_to_parts(serve, make_reasoner):
    odd = {**GOOD, "object_class": "frobnicator", "human_parts": ["grip"], "free_parts": ["nozzle"]}
    url, log = serve("vllm", [("frobnicate", odd)])
    reply = await make_reasoner(url).task(TaskRequest(object_name="frobnicator", task_text="frobnicate"))
    assert reply.human_parts == ["grip"] and len(requests_of(log)) == 1


async def test_the_server_streams_only_when_asked(serve):
    """The flavours stream as the real servers do when a client asks; the provider never asks."""
    import httpx

    url, _ = serve("vllm", [("hi", GOOD)])
    async with httpx.AsyncClient() as client:
        resp = await client.post(f"{url}/chat/completions", json={"model": "replay", "stream": True,
                                                                  "messages": [{"role": "user", "content": "hi"}]})
    assert resp.headers["content-type"] == "text/event-stream"
    assert resp.text.rstrip().endswith("data: [DONE]")


async def test_a_class_left_out_lends_no_parts_to_the_check(serve, make_reasoner):
    """Leave-one-class-out: the reasoner may not know the left-out class's parts, so it cannot hold
    the answer to them either."""
    url, log = serve("vllm", [("hammer a nail", FLUX)])
    reply = await make_reasoner(url, exclude_classes=["screwdriver"]).task(TASK)
    assert reply.human_parts == ["flux capacitor"] and len(requests_of(log)) == 1
