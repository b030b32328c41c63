"""The offline reasoner reads tasks: functions from verbs, named working parts, fallbacks, object
names through synonyms, head nouns and hypernyms; and no answer is written for a benchmark pair."""

from __future__ import annotations

import pytest

from cli.evaluation.toh import PAIRS as TOH_PAIRS
from database.knowledge import load_knowledge, tokens
from services.llm_reasoner.providers.offline import FALLBACK_CONFIDENCE, reason_task


@pytest.fixture(scope="module")
def table():
    return load_knowledge()[0]


@pytest.mark.parametrize(("obj", "task", "held", "free"), [
    ("spoon", "pry the lid off using the handle", ["bowl"], ["handle"]),
    ("mug", "hammer in the tack with its bottom", ["handle"], ["body"]),
    ("knife", "spread the butter with the flat of the blade", ["handle"], ["blade"]),
    ("hammer", "hold the door open with the head", ["handle"], ["head"]),
])
def test_a_named_working_part_stays_free(table, obj, task, held, free):
    answer = reason_task(table, obj, task)
    assert (answer.human_parts, answer.free_parts) == (held, free)
    assert "names the" in answer.rationale or answer.confidence >= 0.8


def test_an_unknown_verb_on_a_known_object_gives_the_conventional_use_flagged(table):
    answer = reason_task(table, "spoon", "fly a kite")
    assert (answer.human_parts, answer.free_parts) == (["handle"], ["bowl"])
    assert answer.confidence == pytest.approx(FALLBACK_CONFIDENCE) and answer.task_function is None
    assert answer.rationale.startswith("Fallback:")


def test_an_unknown_object_still_says_what_the_task_needs(table):
    answer = reason_task(table, "potato masher", "mash the potatoes")
    assert answer.object_class is None and answer.human_parts == [] and answer.confidence <= 0.1
    assert answer.task_function == "flatten" and "strike or press" in answer.rationale


@pytest.mark.parametrize(("name", "want"), [
    ("paring knife", "knife"), ("coffee cup", "mug"), ("frying pan", "pan"), ("cleaver", "knife"),
    ("thermos", "bottle"), ("rubber mallet", "hammer"), ("pair of scissors", "scissors"), ("fish slice", "spatula"),
    ("knife block", None), ("bottle opener", None), ("slice", None), ("teapot", None),
])
def test_object_names_resolve_by_head_noun_synonym_and_hypernym(table, name, want):
    got = table.resolve_object(name)
    assert (got.key if got else None) == want


def test_a_hypernym_is_less_sure_than_a_name(table):
    assert table.resolve_object("cleaver").score < table.resolve_object("knife").score


def test_a_left_out_class_does_not_come_back_through_a_kind_of_it(table):
    without = table.without(["knife", "bottle"])
    for name in ["cleaver", "machete", "paring knife", "thermos", "carafe", "wine bottle"]:
        assert without.resolve_object(name) is None, name
    assert without.resolve_object("rubber mallet").key == "hammer"


def test_listed_uses_hold_the_object_as_usual(table):
    """Unconventional holds (a screwdriver gripped by its shaft) are derived from affordances, never
    written as a use: every use an object lists holds it like its first."""
    for cls, obj in table.objects.items():
        assert all(u.human_parts == obj.uses[0].human_parts for u in obj.uses), cls


def test_no_benchmark_task_is_written_in_the_table(table):
    written = {tokens(p) for f in table.functions.values() for p in f.all_phrases()}
    for pair in TOH_PAIRS:
        t = tokens(pair.task)
        assert len(t) == 1 or t not in written, pair.key


#: Pairs the reader cannot derive once no word of the benchmark's own task sentences is in the lexicon
#: (issue 15): "open a jar" names neither a function nor a working part, so the spoon gets its
#: conventional use; the honest failure, not a phrase to add.
NOT_DERIVABLE = {"spoon/open a jar"}


@pytest.mark.parametrize("pair", [pytest.param(p, marks=pytest.mark.xfail(strict=True, reason="not derivable "
                                                                          "without a benchmark word"))
                                  if p.key in NOT_DERIVABLE else p
                                  for p in TOH_PAIRS if p.group == "unconventional"], ids=lambda p: p.key)
def test_unconventional_benchmark_pairs_are_derived_not_listed(table, pair):
    answer = reason_task(table, pair.object_class, pair.task)
    held = table.canonical_part(pair.human_part, table.objects[pair.object_class].part_names)
    assert answer.human_parts == [held]
    assert answer.confidence < 0.9  # not the confidence of a listed use
