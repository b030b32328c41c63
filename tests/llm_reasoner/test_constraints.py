"""Object-state constraints derived from the task's acts and the parts' affordances: known answers
on the table's objects, and parts no table entry has (so no object-task list can stand behind it)."""

from __future__ import annotations

import pytest

from database.knowledge import PartInfo, load_knowledge
from services.llm_reasoner.constraints import constraints_for, derive_constraints
from services.llm_reasoner.providers.offline import reason_task


@pytest.mark.parametrize(("obj", "task", "expected"), [
    ("mug", "drink some coffee", [("upright", "body")]),
    ("mug", "pour the tea into the pot", [("upright", "body")]),
    ("mug", "hammer a tent peg", []),  # the mug's contents are not what the task uses
    ("bottle", "pour water", [("upright", "body")]),
    ("knife", "cut the bread", [("point_away", "blade")]),
    ("knife", "spread the butter", [("point_away", "blade")]),  # the blade cuts, whatever the task
    ("fork", "eat the salad", [("point_away", "tines")]),
    ("spoon", "stir the soup", []),
    ("screwdriver", "drive a screw", []),
])
def test_constraints_of_the_offline_answers(obj: str, task: str, expected: list[tuple[str, str]]) -> None:
    table = load_knowledge()[0]
    answer = reason_task(table, obj, task)
    constraints = constraints_for(table, answer.object_class, answer.task_function)
    assert [(c.kind, c.part) for c in constraints] == expected
    assert all(c.reason for c in constraints)


def test_bounds_are_the_issue_s() -> None:
    table = load_knowledge()[0]
    by_kind = {c.kind: c.bound_deg for o, f in (("mug", "drink"), ("knife", "cut"))
               for c in constraints_for(table, o, f)}
    assert by_kind == {"upright": 15.0, "point_away": 60.0}


def test_parts_outside_the_table() -> None:
    table = load_knowledge()[0]
    kettle = [PartInfo(name="spout", function="lets it out", affords=["pour"]),
              PartInfo(name="belly", function="holds water", affords=["contain"])]
    saw = [PartInfo(name="grip", function="is held", affords=["grip"]),
           PartInfo(name="teeth", function="bite into wood", affords=["cut"])]
    assert [(c.kind, c.part) for c in derive_constraints(table, kettle, "pour")] == [("upright", "belly")]
    assert derive_constraints(table, kettle, "strike") == []
    assert [(c.kind, c.part) for c in derive_constraints(table, saw, None)] == [("point_away", "teeth")]
    assert constraints_for(table, None, "pour") == []  # an object the table does not know


async def test_the_reasoner_service_replies_with_them(tmp_path) -> None:
    from services.llm_reasoner.reasoner import Reasoner
    from services.llm_reasoner.settings import ReasonerSettings
    from shared.wire.reasoner import TaskRequest

    reasoner = Reasoner.from_settings(ReasonerSettings(provider="offline", cache_dir=str(tmp_path), audit_log="off"))
    reply = await reasoner.task(TaskRequest(object_name="mug", task_text="drink some tea"))
    assert [(c.kind, c.part, c.bound_deg) for c in reply.constraints] == [("upright", "body", 15.0)]
