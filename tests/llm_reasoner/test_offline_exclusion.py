"""Leave-one-class-out: a class left out of the knowledge table is unknown to the offline reasoner
under every name it had, and nothing else changes."""

from __future__ import annotations

import asyncio

import pytest

from database.knowledge import load_knowledge
from services.llm_reasoner.providers import Deadline, make_provider
from services.llm_reasoner.providers.offline import reason_task
from services.llm_reasoner.settings import ReasonerSettings
from shared.settings import load_settings
from shared.wire.reasoner import TaskRequest

FULL, FULL_DIGEST = load_knowledge()


@pytest.mark.parametrize("left_out", sorted(FULL.objects))
def test_a_left_out_class_resolves_under_none_of_its_names(left_out):
    table, digest = load_knowledge(exclude_classes=[left_out])
    assert left_out not in table.objects and digest != FULL_DIGEST
    for name in [left_out, *FULL.objects[left_out].names]:
        assert table.resolve_object(name) is None, (left_out, name, table.resolve_object(name))
    for other in set(FULL.objects) - {left_out}:
        assert table.resolve_object(other).key == other


def test_the_offline_answer_for_a_left_out_class_names_no_class():
    table, _ = load_knowledge(exclude_classes=["spatula"])
    answer = reason_task(table, "fish slice", "flip pancakes")
    assert answer.object_class is None and answer.human_parts == []
    assert reason_task(FULL, "fish slice", "flip pancakes").object_class == "spatula"


def test_exclusion_is_checked_and_order_free():
    with pytest.raises(ValueError, match="unknown classes"):
        load_knowledge(exclude_classes=["spatuala"])
    _, one = load_knowledge(exclude_classes=["ladle", "spatula"])
    _, other = load_knowledge(exclude_classes=["spatula", "ladle"])
    assert one == other
    assert load_knowledge(exclude_classes=[]) == (FULL, FULL_DIGEST)


def test_the_provider_honours_the_setting_from_the_environment():
    settings = load_settings(ReasonerSettings, {"AFT_LLM_EXCLUDE_CLASSES": "spatula, ladle"})
    assert settings.exclude_classes == ["spatula", "ladle"]
    provider = make_provider("offline", settings)
    full = make_provider("offline", ReasonerSettings())
    assert provider.model != full.model  # answers cached with the class known are never reused
    request = TaskRequest(object_name="ladle", task_text="serve soup")
    left_out = asyncio.run(provider.task(request, Deadline.after(5.0))).answer
    known = asyncio.run(full.task(request, Deadline.after(5.0))).answer
    assert left_out.object_class is None and known.object_class == "ladle"
