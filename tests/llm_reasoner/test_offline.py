"""The offline provider on the paper's object-task pairs, unknown inputs and region geometry."""

from __future__ import annotations

import numpy as np
import pytest

from database.knowledge import load_knowledge
from services.llm_reasoner.answers import check_localise, check_match, check_task
from services.llm_reasoner.providers.offline import localise_parts, match_exemplar, reason_task
from shared.wire.reasoner import ExemplarSummary, LocaliseRequest, MatchRequest, TaskRequest
from tests.llm_reasoner.conftest import LIBRARY, PROFILES, profile_regions


@pytest.fixture(scope="module")
def table():
    return load_knowledge()[0]


PAIRS = [  # object, task, held, free (paper Sec. 4.4-4.5): conventional uses the table lists
    ("spoon", "stir the soup", ["handle"], ["bowl"]),
    ("frying pan", "cook some eggs", ["handle"], ["body"]),
    ("screwdriver", "drive a screw", ["handle"], ["shaft"]),
    ("mug", "drink coffee", ["handle"], ["body"]),
    ("knife", "cut the bread", ["handle"], ["blade"]),
    ("scissors", "cut paper", ["handle"], ["blade"]),
    ("hammer", "hammer a nail", ["handle"], ["head"]),
    ("bottle", "pour water", ["body"], ["neck"]),
]


@pytest.mark.parametrize(("obj", "task", "held", "free"), PAIRS)
def test_task_reasoning_on_the_papers_pairs(table, obj, task, held, free):
    answer = reason_task(table, obj, task)
    check_task(answer, TaskRequest(object_name=obj, task_text=task))
    assert (answer.human_parts, answer.free_parts) == (held, free)
    assert answer.confidence >= 0.8
    assert answer.how_task_is_done and answer.rationale


UNCONVENTIONAL = [  # derived from what the parts afford, at a derived use's confidence
    ("screwdriver", "I want to hammer a nail", ["shaft"], ["handle"]),
    ("spoon", "prise the lid off the tin", ["bowl"], ["handle"]),
    ("toothbrush", "push a pin", ["head"], ["handle"]),
]


@pytest.mark.parametrize(("obj", "task", "held", "free"), UNCONVENTIONAL)
def test_unconventional_uses_are_derived_from_affordances(table, obj, task, held, free):
    answer = reason_task(table, obj, task)
    check_task(answer, TaskRequest(object_name=obj, task_text=task))
    assert (answer.human_parts, answer.free_parts) == (held, free)
    assert 0.35 <= answer.confidence <= 0.6
    assert f"must stay free to {answer.task_function}" in answer.rationale


def test_screwdriver_for_hammering_is_held_by_the_shaft(table):
    answer = reason_task(table, "screwdriver", "hammer")
    assert "shaft" in answer.how_task_is_done and "strike" in answer.how_task_is_done


def test_unlisted_task_is_derived_from_affordances(table):
    answer = reason_task(table, "ladle", "pour the soup")  # the table lists only "serve" for a ladle
    assert (answer.human_parts, answer.free_parts) == (["handle"], ["bowl"])
    assert 0.3 < answer.confidence < 0.8


def test_an_unknown_object_is_refused_honestly(table):
    answer = reason_task(table, "flux capacitor", "stir the soup")
    assert answer.object_class is None
    assert answer.human_parts == [] and answer.free_parts == []
    assert answer.confidence <= 0.1 and "not in the knowledge table" in answer.rationale
    assert answer.task_function == "stir"


@pytest.mark.parametrize(("obj", "task", "held", "free"), [
    ("knife", "hammer a nail", ["handle"], ["blade"]),  # no part of a knife strikes
    ("knife", "lever the crate open", ["handle"], ["blade"]),  # nor is known to pry
])
def test_a_known_task_no_part_affords_gets_the_conventional_use_at_low_confidence(table, obj, task, held, free):
    answer = reason_task(table, obj, task)
    assert (answer.human_parts, answer.free_parts) == (held, free)
    assert 0.2 <= answer.confidence <= 0.35  # above the pipeline's trust floor, below any derived use
    assert "No part" in answer.rationale and "as usual" in answer.rationale


MATCHES = [  # object, task, query parts, exemplar, (held pair), (working pair)
    ("spoon", "stir the soup", [], "pan-cook", ("handle", "handle"), ("bowl", "body")),
    ("screwdriver", "hammer a nail", ["handle", "shaft"], "hammer-hammer", ("shaft", "handle"), ("handle", "head")),
    ("screwdriver", "drive a screw", [], "hammer-hammer", ("handle", "handle"), ("shaft", "head")),
    ("mug", "drink tea", [], "mug-drink", ("handle", "handle"), ("body", "body")),
    ("pan", "cook", [], "pan-cook", ("handle", "handle"), ("body", "body")),
    ("hammer", "hammer", [], "hammer-hammer", ("handle", "handle"), ("head", "head")),
    ("bottle", "pour water", ["body", "cap"], "bottle-drink", ("body", "body"), ("cap", "neck")),
]


@pytest.mark.parametrize(("obj", "task", "parts", "exemplar", "held", "working"), MATCHES)
def test_match_picks_the_functionally_similar_exemplar(table, obj, task, parts, exemplar, held, working):
    request = MatchRequest(object_name=obj, task_text=task, query_parts=parts, exemplars=LIBRARY)
    answer = match_exemplar(table, request)
    check_match(answer, request)
    assert answer.exemplar_id == exemplar
    pairs = [(p.query_part, p.exemplar_part) for p in answer.alignment_parts]
    assert pairs == [held, working]
    assert answer.human_parts_on_exemplar == next(e.human_parts for e in LIBRARY if e.id == exemplar)
    assert answer.confidence > 0.3


def test_self_match_is_more_confident_than_a_cross_class_match(table):
    same = match_exemplar(table, MatchRequest(object_name="mug", task_text="drink", exemplars=LIBRARY))
    cross = match_exemplar(table, MatchRequest(object_name="spoon", task_text="stir", exemplars=LIBRARY))
    assert same.confidence > cross.confidence


def test_match_of_an_unknown_object_uses_its_part_names_with_low_confidence(table):
    request = MatchRequest(object_name="gizmo", task_text="hammer", query_parts=["handle", "head"], exemplars=LIBRARY)
    answer = match_exemplar(table, request)
    assert answer.exemplar_id == "hammer-hammer"
    assert answer.confidence < 0.5


@pytest.mark.parametrize(("obj", "task", "parts"), [("gizmo", "hammer", []),
                                                    ("gizmo", "fly a kite", ["handle", "head"])])
def test_match_refuses_what_it_cannot_reason_about(table, obj, task, parts):
    request = MatchRequest(object_name=obj, task_text=task, query_parts=parts, exemplars=LIBRARY)
    answer = match_exemplar(table, request)
    check_match(answer, request)
    assert answer.exemplar_id is None and answer.part_mapping == [] and answer.confidence == 0.0


@pytest.mark.parametrize("obj", sorted(PROFILES))
@pytest.mark.parametrize("reverse", [False, True])
def test_localise_names_regions_from_shape_priors(table, obj, reverse):
    profile, truth = PROFILES[obj]
    regions, length = profile_regions(profile, reverse=reverse)
    truth = truth[::-1] if reverse else truth
    request = LocaliseRequest(object_name=obj, regions=regions, object_length_m=length)
    answer = localise_parts(table, request)
    check_localise(answer, request)
    assert [lab.part for lab in answer.labels] == truth
    assert min(lab.confidence for lab in answer.labels) > 0.3


def test_localise_unknown_object_with_part_names_uses_generic_priors(table):
    profile, truth = PROFILES["hammer"]
    regions, length = profile_regions(profile)
    request = LocaliseRequest(object_name="mystery tool", regions=regions, object_length_m=length,
                              known_part_names=["head", "handle"])
    answer = localise_parts(table, request)
    assert [lab.part for lab in answer.labels] == truth
    known = localise_parts(table, LocaliseRequest(object_name="hammer", regions=regions, object_length_m=length))
    assert max(lab.confidence for lab in answer.labels) < max(lab.confidence for lab in known.labels)


def test_localise_unknown_object_without_part_names_says_unknown(table):
    regions, length = profile_regions(PROFILES["hammer"][0])
    answer = localise_parts(table, LocaliseRequest(object_name="mystery tool", regions=regions, object_length_m=length))
    assert {lab.part for lab in answer.labels} == {"unknown"}
    assert all(lab.confidence == 0.0 for lab in answer.labels)


def test_localise_keeps_the_callers_part_names(table):
    regions, length = profile_regions(PROFILES["bottle"][0])
    request = LocaliseRequest(object_name="bottle", regions=regions, object_length_m=length,
                              known_part_names=["cap", "body"])
    answer = localise_parts(table, request)
    check_localise(answer, request)
    assert [lab.part for lab in answer.labels] == ["body"] * 6 + ["cap"] * 2


@pytest.mark.parametrize("obj", sorted(PROFILES))
def test_localise_is_robust_to_shape_variation(table, obj):
    rng = np.random.default_rng(7)
    accuracies = []
    for trial in range(20):
        profile, truth = PROFILES[obj]
        profile = [(seg * rng.uniform(0.8, 1.2), w * rng.uniform(0.75, 1.25), t * rng.uniform(0.75, 1.25))
                   for seg, w, t in profile]
        regions, length = profile_regions(profile, reverse=bool(trial % 2))
        truth = truth[::-1] if trial % 2 else truth
        answer = localise_parts(table, LocaliseRequest(object_name=obj, regions=regions, object_length_m=length))
        accuracies.append(np.mean([lab.part == want for lab, want in zip(answer.labels, truth, strict=True)]))
    assert np.mean(accuracies) >= 0.95


def _by_shape(*entries: tuple[str, str, list[str], list[str], float]) -> list[ExemplarSummary]:
    """Exemplars as shape retrieval offers them: (id, class, parts, usually held, shape similarity)."""
    return [ExemplarSummary(id=i, object_class=c, task="", part_names=p, human_parts=h, shape_similarity=s)
            for i, c, p, h, s in entries]


SPOON = ("spoon-stir", "spoon", ["handle", "bowl"], ["handle"], 0.6)
HAMMER = ("hammer-hammer", "hammer", ["handle", "head"], ["handle"], 0.4)
SCREWDRIVER = ("screwdriver-screw", "screwdriver", ["handle", "shaft"], ["handle"], 0.5)


def test_an_unknown_object_takes_the_similar_exemplar_whose_parts_can_do_the_task(table):
    # a meat tenderiser is in no entry; it looks more like the spoon, but only the hammer's head can pound
    request = MatchRequest(object_name="meat tenderiser", task_text="pound the steak flat",
                           exemplars=_by_shape(SPOON, HAMMER))
    answer = match_exemplar(table, request)
    check_match(answer, request)
    assert answer.exemplar_id == "hammer-hammer" and answer.human_parts_on_exemplar == ["handle"]
    assert answer.confidence == pytest.approx(0.4 * 0.6)
    assert "pound" in answer.rationale and "hammer-hammer" in answer.rationale


def test_the_part_held_is_the_one_the_task_leaves_not_the_exemplars_usual_one(table):
    # an awl, to knock a peg in: like a screwdriver, whose blunt handle end takes the blow, so it is held by the shaft
    request = MatchRequest(object_name="awl", task_text="knock the tent peg in", exemplars=_by_shape(SCREWDRIVER))
    answer = match_exemplar(table, request)
    check_match(answer, request)
    assert answer.human_parts_on_exemplar == ["shaft"]


def test_without_an_exemplar_that_affords_the_task_the_most_similar_is_held_as_usual(table):
    for task, confidence in (("drive a screw", 0.3), ("frobnicate the widget", 0.25)):
        request = MatchRequest(object_name="gizmo", task_text=task, exemplars=_by_shape(SPOON, HAMMER))
        answer = match_exemplar(table, request)
        check_match(answer, request)
        assert answer.exemplar_id == "spoon-stir" and answer.human_parts_on_exemplar == ["handle"]
        assert answer.confidence == pytest.approx(0.6 * confidence)


def test_a_left_out_class_is_not_known_through_its_exemplar(table):
    # with the screwdriver left out of the table, its handle is a handle in general (no blunt end to strike with)
    request = MatchRequest(object_name="awl", task_text="knock the tent peg in", exemplars=_by_shape(SCREWDRIVER))
    answer = match_exemplar(table.without(["screwdriver"]), request)
    assert answer.human_parts_on_exemplar == ["handle"]
    assert answer.confidence == pytest.approx(0.5 * 0.3)
