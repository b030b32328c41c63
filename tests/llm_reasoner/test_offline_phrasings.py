"""``aft-handover reason`` on twenty everyday requests that are not in the knowledge table.

Written before the lexicon was tuned and kept out of it: paraphrases of known tasks, multi-word and
more specific object names, and tasks that name the part doing the work. None is a pair of
``eval toh``. The issue asks for at least 17 of 20 answered with the part a person holds.
"""

from __future__ import annotations

import json

import pytest

from database.knowledge import load_knowledge, tokens
from tests.llm_reasoner.test_cli import run

#: object, task, the part a person holds (a part name of the class in the knowledge table).
PHRASINGS: tuple[tuple[str, str, str], ...] = (
    # paraphrases of known tasks
    ("mug", "have a cup of tea", "handle"),
    ("fork", "twirl the spaghetti", "handle"),
    ("torch", "find the cat under the sofa", "body"),
    ("ladle", "spoon the gravy over the potatoes", "handle"),
    ("rubber mallet", "tap the tent pegs into the ground", "handle"),
    ("wrench", "knock the rusty hinge pin out", "handle"),
    ("flashlight", "check the fuse box in the basement", "body"),
    ("wooden spoon", "beat the cake batter", "handle"),
    # multi-word and more specific names
    ("paring knife", "dice the carrots", "handle"),
    ("old toothbrush", "scrub the grout", "handle"),
    ("cast iron skillet", "sear a steak", "handle"),
    ("cleaver", "chop the ribs into pieces", "handle"),
    ("carafe", "top up everyone's glasses", "body"),
    ("adjustable spanner", "loosen the wheel nuts", "handle"),
    ("kitchen scissors", "trim the fat off the chicken", "handle"),
    # the task names the part that does the work
    ("spoon", "lever the lid up with the end of the handle", "bowl"),
    ("screwdriver", "tap the nail in with the back of the handle", "shaft"),
    ("bottle", "crack the walnuts with its bottom", "neck"),
    ("toothbrush", "poke the reset button using the end of the handle", "head"),
    ("butter knife", "prise the lid off the paint tin using the tip", "handle"),
)

#: Of the 20, at least this many must come back with the held part (the issue's bar).
MIN_ANSWERED = 17


@pytest.fixture
def ask(capsys):
    def _ask(obj: str, task: str) -> dict:
        assert run(["--object", obj, "--task", task, "--json"]) == 0
        return json.loads(capsys.readouterr().out)[0]
    return _ask


def test_the_phrasings_are_not_in_the_table():
    table = load_knowledge()[0]
    written = {tokens(p) for f in table.functions.values() for p in f.all_phrases()}
    written |= {tokens(n) for o in table.objects.values() for n in o.names}
    for obj, task, _ in PHRASINGS:
        assert tokens(task) not in written, task
        assert tokens(obj) not in written or len(tokens(obj)) == 1, obj


def test_reason_answers_most_unseen_phrasings_with_the_held_part(ask):
    misses = []
    for obj, task, held in PHRASINGS:
        reply = ask(obj, task)
        if reply["human_parts"] != [held] or reply["confidence"] < 0.2:
            misses.append(f"{obj} / {task}: held {reply['human_parts']} ({reply['confidence']:.2f}), want {held}")
    answered = len(PHRASINGS) - len(misses)
    print(f"answered {answered} of {len(PHRASINGS)}; misses: {misses}")
    assert answered >= MIN_ANSWERED, misses
