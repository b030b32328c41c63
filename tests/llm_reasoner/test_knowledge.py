"""The knowledge table: it validates, and its look-ups resolve everyday phrasing."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from database.knowledge import DEFAULT_PATH, load_knowledge, phrase_score, stem, tokens


@pytest.fixture(scope="module")
def table():
    return load_knowledge()[0]


def test_table_covers_the_papers_classes_and_holdouts(table):
    for name in ["mug", "hammer", "pan", "knife", "screwdriver", "scissors", "spoon", "flashlight", "bottle",
                 "spatula", "wrench", "fork", "ladle", "toothbrush"]:
        obj = table.objects[name]
        assert len(obj.parts) >= 2 and obj.uses
        assert all(p.shape and p.function and p.affords for p in obj.parts)
        assert any("grip" in p.affords for p in obj.parts)


@pytest.mark.parametrize(("word", "want"), [("stirring", "stir"), ("hammered", "hammer"), ("cutting", "cut"),
                                            ("screws", "screw"), ("glasses", "glass"), ("pouring", "pour"),
                                            ("scissors", "scissor"), ("brushes", "brush")])
def test_stem(word, want):
    assert stem(word) == want


def test_tokens_drop_stop_words():
    assert tokens("Hand me the screwdriver, I want to hammer a nail!") == ("screwdriver", "hammer", "nail")


def test_phrase_score_tolerates_typos_but_not_other_words():
    assert phrase_score(tokens("scissors"), tokens("scisors")) > 0.85
    assert phrase_score(tokens("hammer"), tokens("spanner")) == 0.0


@pytest.mark.parametrize(("text", "want"), [("wooden spoon", "spoon"), ("a frying pan", "pan"), ("coffee cup", "mug"),
                                            ("Screwdrivers", "screwdriver"), ("torch", "flashlight"),
                                            ("kitchen knives", "knife"), ("flux capacitor", None)])
def test_resolve_object(table, text, want):
    got = table.resolve_object(text)
    assert (got.key if got else None) == want


@pytest.mark.parametrize(("text", "want"), [("stir the soup", "stir"), ("to hammer a nail", "strike"),
                                            ("tighten the grub screw", "drive"), ("tighten the wheel nuts", "turn"),
                                            ("pop the lid off", "pry"), ("brush my teeth", "brush"),
                                            ("open the jar", None), ("fly a kite", None)])
def test_resolve_task(table, text, want):
    got = table.resolve_task(text)
    assert (got.key if got else None) == want


def test_a_remembered_task_reading_is_the_reading_and_the_memory_is_bounded(table, monkeypatch):
    table._resolved_tasks.clear()  # what the other tests left
    monkeypatch.setattr("database.knowledge.RESOLVED_TASKS_KEPT", 3)
    texts = ["stir the soup", "open the jar", "to hammer a nail", "brush my teeth", "stir the soup"]
    for text in texts:
        reading = table.read_task(text)
        want = (reading.function, reading.score) if reading.function else None
        got = table.resolve_task(text)
        assert (got and (got.key, got.score)) == want, text
        assert table.resolve_task(text) is got  # remembered, not read again
        assert len(table._resolved_tasks) <= 3


def test_no_thing_acted_on_of_the_lexicon_is_a_word_of_the_benchmarks_tasks(table):
    """``eval toh`` measures the reading, not the table: no patient phrase of a function may occur in a
    task sentence of the benchmark ("jar" under prying once did the work of the phrase "open a jar")."""
    from cli.evaluation.toh import PAIRS
    from database.lexicon import find_phrase

    found = [(name, patient, pair.key) for name, f in table.functions.items() for patient in f.patients
             for pair in PAIRS if find_phrase(tokens(patient), tokens(pair.task))]
    assert found == []


@pytest.mark.parametrize(("name", "candidates", "want"), [
    ("handle end", ["handle", "blade"], "handle"), ("blade tip", ["handle", "blade"], "blade"),
    ("cap", ["body", "neck"], "neck"), ("finger loops", ["handle", "blade"], "handle"),
    ("Handles", ["handle", "blade"], "handle"), ("wheel", ["handle", "blade"], None)])
def test_canonical_part(table, name, candidates, want):
    assert table.canonical_part(name, candidates) == want


def test_bad_tables_are_refused(tmp_path):
    raw = json.loads(DEFAULT_PATH.read_text())
    raw["objects"]["mug"]["uses"][0]["human_parts"] = ["lid"]
    bad = tmp_path / "k.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ValidationError, match="unknown parts"):
        load_knowledge(bad)
    raw = json.loads(DEFAULT_PATH.read_text())
    raw["objects"]["mug"]["parts"][0]["shape"]["roundness"] = [0, 1]
    bad.write_text(json.dumps(raw))
    with pytest.raises(ValidationError, match="unknown shape feature"):
        load_knowledge(bad)


def test_content_hash_changes_with_the_table(tmp_path):
    copy = tmp_path / "k.json"
    copy.write_text(DEFAULT_PATH.read_text())
    _, before = load_knowledge(copy)
    raw = json.loads(copy.read_text())
    raw["version"] = 2
    copy.write_text(json.dumps(raw))
    _, after = load_knowledge(copy)
    assert before != after


def test_the_generators_part_names_resolve_to_the_tables(table):
    import numpy as np

    from database.shapes.classes import BUILDERS

    for object_class, builder in BUILDERS.items():
        names = builder(np.random.default_rng(0)).part_names
        resolved = [table.canonical_part(n, table.objects[object_class].part_names) for n in names]
        assert None not in resolved and len(set(resolved)) == len(names), (object_class, names, resolved)


def test_different_tasks_or_classes_never_count_as_the_same(table):
    assert table.functions["flip"].tags == table.functions["cook"].tags
    assert table.task_similarity("flip", "cook") < 1.0 == table.task_similarity("cook", "cook")
    assert table.object_similarity("screwdriver", "wrench") < 1.0


@pytest.mark.parametrize(("nouns", "error"), [({"cleaver": "chopper"}, "leads to no object class"),
                                              ({"gadget": "widget", "widget": "gadget"}, "in a circle")])
def test_a_noun_must_lead_to_a_class(tmp_path, nouns, error):
    raw = json.loads(DEFAULT_PATH.read_text())
    raw["nouns"] = {**raw["nouns"], **nouns}
    bad = tmp_path / "k.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ValidationError, match=error):
        load_knowledge(bad)
