"""The sampler's per-candidate sorts and pieces against the two-key lexsort they replace."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.cloud import piece_around_zero, piece_from_largest, sort_by_candidate


def pairs(seed: int, ties: bool, nan: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sparse (candidate, point, value) pairs grouped by candidate, as np.nonzero gives them; ``ties``
    repeats values inside a candidate (and ±0), ``nan`` adds NaNs."""
    rng = np.random.default_rng(seed)
    e = np.sort(rng.integers(0, 40, 3000))
    p = rng.integers(0, 500, 3000)
    values = rng.uniform(-0.08, 0.08, 3000)
    if ties:
        values = np.round(values, 2)
        values[rng.integers(0, 3000, 50)] = -0.0
    if nan:
        values[rng.integers(0, 3000, 20)] = np.nan
    return e, p, values


@pytest.mark.parametrize(("ties", "nan"), [(False, False), (True, False), (True, True)])
def test_sort_by_candidate_is_the_two_key_lexsort(ties: bool, nan: bool) -> None:
    e, p, values = pairs(1, ties, nan)
    order = np.lexsort((values, e))
    for got, want in zip(sort_by_candidate(e, p, values), (e[order], p[order], values[order]), strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(("ties", "nan"), [(False, False), (True, False), (True, True)])
def test_the_pieces_are_those_of_the_lexsort(ties: bool, nan: bool) -> None:
    """The pieces as the lexsort implementations of 532fcb7 cut them (same points, same order)."""
    e, p, values = pairs(2, ties, nan)
    gap = 0.01

    order = np.lexsort((-values, e))
    se, sp, sv = e[order], p[order], values[order]
    cut = np.r_[False, (sv[:-1] - sv[1:] > gap) & (se[:-1] == se[1:])]
    gaps = np.cumsum(cut)
    first = np.r_[True, se[1:] != se[:-1]]
    keep = gaps == np.maximum.accumulate(np.where(first, gaps, 0))
    for got, want in zip(piece_from_largest(e, p, values, gap), (se[keep], sp[keep], sv[keep]), strict=True):
        np.testing.assert_array_equal(got, want)

    order = np.lexsort((values, e))
    se, sp, sv = e[order], p[order], values[order]
    run = np.cumsum(np.r_[True, (sv[1:] - sv[:-1] > gap) | (se[1:] != se[:-1])])
    nearest = np.lexsort((np.abs(sv), se))
    first = np.r_[True, se[nearest][1:] != se[nearest][:-1]]
    run_of = np.zeros(se.max() + 1, dtype=np.int64)
    run_of[se[nearest][first]] = run[nearest][first]
    keep = run == run_of[se]
    for got, want in zip(piece_around_zero(e, p, values, gap), (se[keep], sp[keep], sv[keep]), strict=True):
        np.testing.assert_array_equal(got, want)
