"""``eval ends`` (the README's "Which end is held" figures) on a tiny configuration: two exemplars,
one held-out seed, one view each."""

from __future__ import annotations

import pytest

from cli.eval_ends import RESERVED_SEEDS_HELP
from cli.evaluation.ends import (
    EVAL_TOH_SEEDS,
    MODES,
    STAGES,
    WHICH,
    EndsSettings,
    evaluate_ends,
    markdown,
    not_held_out,
)
from cli.evaluation.toh.pairs import SHAPE_SEED
from database.exemplars import DEFAULT_ENTRIES, load_library

TWO = ("hammer", "spoon")


@pytest.fixture(scope="module")
def two_exemplars() -> list:
    return [ex for ex in load_library() if ex.object_class in TWO]


def _settings(top_k: int) -> EndsSettings:
    return EndsSettings(top_k=top_k, seeds=(8300,), views=1, n_points=1500)


def test_counts_are_consistent(two_exemplars) -> None:
    report = evaluate_ends(_settings(2), two_exemplars)
    results = report["results"]
    assert set(results) == {m for m, _ in MODES} and all(set(r) == set(WHICH) for r in results.values())
    assert 1 <= report["views"] <= len(TWO)
    for mode, per_which in results.items():
        for which, stages in per_which.items():
            assert set(stages) == set(STAGES)
            assert stages["before"]["total"] == stages["after"]["total"], (mode, which)
            for c in stages.values():
                assert 0 <= c["right"] <= c["total"]
                assert (c["percent"] is None) == (c["total"] == 0)
                assert c["percent"] is None or 0.0 <= c["percent"] <= 100.0
        # at most one best and top_k readings per view; with one exemplar per class left, loco has no own class
        assert per_which["best"]["before"]["total"] <= report["views"]
        assert per_which["all"]["before"]["total"] <= 2 * report["views"]
    assert results["loco"]["own"]["before"]["total"] == 0
    assert results["own_in"]["all"]["before"]["total"] >= results["own_in"]["own"]["before"]["total"]
    assert "| in | the most similar |" in markdown(report) and "the own class's | 0/0" not in markdown(report)


def test_one_exemplar_keeps_its_own_reading(two_exemplars) -> None:
    """With the top 1 alone, agree_on_ends has nothing to vote with: the best is clearly the best
    (no runner-up of another class) and keeps its reading, so after equals before in every cell."""
    results = evaluate_ends(_settings(1), two_exemplars)["results"]
    for per_which in results.values():
        for stages in per_which.values():
            assert stages["before"] == stages["after"]
    assert results["own_in"]["best"]["before"]["total"] >= 1


def test_library_and_eval_toh_seeds_are_not_held_out() -> None:
    assert not_held_out([1, 5, 7100, 7101, 8300, 8301]) == [1, 5, 7100, 7101]
    library = sorted({entry[4] for entry in DEFAULT_ENTRIES})
    assert library == list(range(library[0], library[-1] + 1))  # the help says them as one range
    said = f"neither the library's ({library[0]}-{library[-1]}) nor eval toh's ({SHAPE_SEED}-{SHAPE_SEED + 99})"
    assert EVAL_TOH_SEEDS == 100 and said == RESERVED_SEEDS_HELP


def test_a_class_the_library_lacks_is_refused(two_exemplars) -> None:
    with pytest.raises(ValueError, match="teapot"):
        evaluate_ends(EndsSettings(classes=("teapot",)), two_exemplars)
