"""Prompt templates, answer parsing, the strict schema, settings from the environment, the registry."""

from __future__ import annotations

import pytest

from services.llm_reasoner.answers import AnswerError, extract_json, parse_answer, strict_json_schema
from services.llm_reasoner.cache import cache_key
from services.llm_reasoner.prompts import PromptTemplate, available_versions, load_prompts
from services.llm_reasoner.providers import PROVIDERS, make_provider
from services.llm_reasoner.providers.chat import retry_after_s
from services.llm_reasoner.settings import ReasonerSettings
from shared.settings import load_settings
from shared.wire.reasoner import MatchAnswer, TaskAnswer, TaskRequest


def test_every_prompt_version_is_a_complete_set():
    assert available_versions()
    for version in available_versions():
        prompts = load_prompts(version)
        assert set(prompts.templates) == {"task", "localise", "match", "repair"}
        assert prompts["task"].sections[0][0] == "system"


def test_render_fills_placeholders_and_refuses_missing_ones():
    messages = load_prompts()["task"].render(object_name="spoon", task_text="stir", schema="{}")
    assert "spoon" in messages[1]["content"] and "$" not in messages[1]["content"]
    with pytest.raises(KeyError):
        load_prompts()["task"].render(object_name="spoon")
    with pytest.raises(ValueError, match="sections"):
        PromptTemplate.parse("broken", "no sections here")


def test_unknown_prompt_version_is_an_error():
    with pytest.raises(FileNotFoundError, match="v999"):
        load_prompts(999)


@pytest.mark.parametrize("text", ['{"a": 1}', '```json\n{"a": 1}\n```', 'Here you go: {"a": 1} Hope it helps.'])
def test_extract_json(text):
    assert extract_json(text) == {"a": 1}


def test_parse_answer_reports_what_is_wrong():
    request = TaskRequest(object_name="spoon", task_text="stir")
    with pytest.raises(AnswerError, match="human_parts"):
        parse_answer('{"object_class": "spoon"}', TaskAnswer, "task", request)
    both = ('{"object_class": "spoon", "how_task_is_done": "x", "human_parts": ["handle"], '
            '"free_parts": ["handle"], "rationale": "r", "confidence": 0.5}')
    with pytest.raises(AnswerError, match="held and as free"):
        parse_answer(both, TaskAnswer, "task", request)


def test_strict_schema_requires_everything_and_forbids_extras():
    schema = strict_json_schema(MatchAnswer)

    def objects(node):
        if isinstance(node, dict):
            if node.get("type") == "object":
                yield node
            for v in node.values():
                yield from objects(v)
        elif isinstance(node, list):
            for v in node:
                yield from objects(v)

    found = list(objects(schema))
    assert len(found) >= 2  # the answer and PartPair
    for obj in found:
        assert obj["additionalProperties"] is False and set(obj["required"]) == set(obj["properties"])
    assert "maxLength" not in str(schema) and "title" not in schema


def test_retry_after_parsing():
    assert retry_after_s("2.5") == 2.5
    assert retry_after_s(None) is None
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00 GMT") == 0.0  # in the past
    assert retry_after_s("soon") is None


def test_settings_from_the_environment():
    env = {"AFT_LLM_PROVIDER": "ollama", "AFT_LLM_BASE_URL": "http://gpu-box:11434/", "AFT_LLM_MODEL": "qwen2.5:7b",
           "AFT_LLM_TIMEOUT_S": "12", "AFT_LLM_FALLBACK": "offline", "AFT_LLM_MAX_RETRIES": "4"}
    s = load_settings(ReasonerSettings, env)
    assert (s.provider, s.resolved_base_url(), s.resolved_model(), s.timeout_s, s.fallback, s.max_retries) == \
        ("ollama", "http://gpu-box:11434", "qwen2.5:7b", 12.0, "offline", 4)
    assert load_settings(ReasonerSettings, {}).provider == "offline"
    assert "sk-" not in repr(load_settings(ReasonerSettings, {"AFT_LLM_API_KEY": "sk-secret"}))


def test_api_key_file(tmp_path):
    key = tmp_path / "key"
    key.write_text("sk-from-file\n")
    assert ReasonerSettings(api_key_file=key).resolved_api_key() == "sk-from-file"


def test_registry(monkeypatch):
    PROVIDERS.get("offline")  # imported (and registered) before the copy, not into it: later tests need it
    monkeypatch.setattr(PROVIDERS, "_factories", dict(PROVIDERS._factories))
    assert {"offline", "openai", "ollama"} <= set(PROVIDERS.names())
    with pytest.raises(KeyError, match="known: "):
        make_provider("magic", ReasonerSettings())

    @PROVIDERS.register("echo-offline")
    def echo(settings):
        return make_provider("offline", settings)

    assert make_provider("echo-offline", ReasonerSettings()).name == "offline"


def test_cache_key_depends_on_every_part_of_the_identity():
    request = TaskRequest(object_name="spoon", task_text="stir")
    base = cache_key("openai", "m", "v1", "task", request)
    assert base == cache_key("openai", "m", "v1", "task", TaskRequest(object_name="spoon", task_text="stir"))
    others = {cache_key("ollama", "m", "v1", "task", request), cache_key("openai", "m2", "v1", "task", request),
              cache_key("openai", "m", "v2", "task", request),
              cache_key("openai", "m", "v1", "task", TaskRequest(object_name="spoon", task_text="eat"))}
    assert base not in others and len(others) == 4
