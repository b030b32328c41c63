"""``match`` without exemplars in the request reads the database's exemplar library."""

from __future__ import annotations

import sys

import pytest

import database.exemplars
from services.llm_reasoner.providers import ProviderError
from services.llm_reasoner.reasoner import Reasoner
from services.llm_reasoner.settings import ReasonerSettings
from shared.errors import ErrorCode
from shared.wire.reasoner import MatchRequest


@pytest.fixture
async def reasoner():
    r = Reasoner.from_settings(ReasonerSettings(audit_log="off"))
    yield r
    await r.aclose()


async def test_match_reads_the_bundled_library_once_until_it_changes(reasoner, monkeypatch):
    calls = []
    real = database.exemplars.load_library

    def counting(root=None):
        calls.append(root)
        return real(root)

    monkeypatch.setattr(database.exemplars, "load_library", counting)
    reply = await reasoner.match(MatchRequest(object_name="screwdriver", task_text="hammer a nail"))
    assert reply.exemplar_id == "hammer-hammer"
    assert [(p.query_part, p.exemplar_part) for p in reply.alignment_parts] == [("shaft", "handle"), ("handle", "head")]
    reply = await reasoner.match(MatchRequest(object_name="pan", task_text="fry eggs"))
    assert reply.exemplar_id == "pan-cook"
    library = {e.id: e for e in real()}
    assert {p.exemplar_part for p in reply.part_mapping} <= set(library["pan-cook"].part_names)
    assert len(calls) == 1


async def test_an_exemplar_added_is_read_on_the_next_request(reasoner, tmp_path, monkeypatch):
    """The library is read again when its manifest changes (a user adds an exemplar), not on a timer."""
    import shutil

    root = tmp_path / "exemplars"
    shutil.copytree(database.exemplars.DEFAULT_ROOT, root)
    monkeypatch.setenv("AFT_EXEMPLAR_DIR", str(root))
    calls = []
    real = database.exemplars.load_library
    monkeypatch.setattr(database.exemplars, "load_library", lambda r=None: calls.append(r) or real(r))
    before = await reasoner.library()
    assert await reasoner.library() is before and len(calls) == 1
    mug = database.exemplars.get_exemplar("mug-drink", root)
    database.exemplars.add_exemplar("cup-drink", "mug", "drink", mug.vertices, mug.faces, mug.part_labels,
                                    list(mug.part_names), mug.human_parts, root=root)
    after = await reasoner.library()
    assert len(calls) == 2 and {e.id for e in after} == {e.id for e in before} | {"cup-drink"}


async def test_no_library_is_a_coded_error(reasoner, monkeypatch):
    monkeypatch.setitem(sys.modules, "database.exemplars", None)  # import fails
    with pytest.raises(ProviderError) as err:
        await reasoner.match(MatchRequest(object_name="spoon", task_text="stir"))
    assert err.value.code == ErrorCode.FAILED_PRECONDITION


async def test_warm_up_reads_the_library_and_leaves_no_answer_behind(tmp_path, monkeypatch):
    """The service's setup warms the reasoner: the library is read then (not on the first request),
    and its practice answers are neither cached nor audited."""
    calls = []
    real = database.exemplars.load_library
    monkeypatch.setattr(database.exemplars, "load_library", lambda root=None: calls.append(root) or real(root))
    audit = tmp_path / "audit.jsonl"
    r = Reasoner.from_settings(ReasonerSettings(audit_log=str(audit)))
    try:
        await r.warm_up()
        assert len(calls) == 1 and len(r.cache) == 0 and not audit.exists()
        reply = await r.match(MatchRequest(object_name="screwdriver", task_text="hammer a nail"))
        assert reply.exemplar_id == "hammer-hammer" and not reply.cached
        assert len(calls) == 1 and len(r.cache) == 1
    finally:
        await r.aclose()


async def test_warm_up_without_a_library_still_serves(reasoner, monkeypatch):
    monkeypatch.setitem(sys.modules, "database.exemplars", None)  # import fails
    await reasoner.warm_up()
    with pytest.raises(ProviderError):
        await reasoner.match(MatchRequest(object_name="spoon", task_text="stir"))
