"""Pure functions of part localisation on known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from services.llm_reasoner.localisation import (
    MISSING_PART_COST,
    part_centres,
    range_log_likelihood,
    region_features,
    region_log_likelihood,
    segment_regions,
)
from tests.llm_reasoner.conftest import profile_regions


def test_range_log_likelihood():
    ll = range_log_likelihood(np.array([0.5, 0.2, 0.9, 0.28]), 0.3, 0.7, scale=0.1)
    np.testing.assert_allclose(ll, [0.0, -1.0, -4.0, -0.04])


def test_region_features_sort_along_the_axis_and_are_scale_free():
    regions, length = profile_regions([(0.1, 0.02, 0.01), (0.1, 0.04, 0.04)])
    shuffled = regions[::-1]
    f = region_features(shuffled, length)
    np.testing.assert_array_equal(f.order, [1, 0])
    np.testing.assert_allclose(f.width_rel, [0.5, 1.0])
    np.testing.assert_allclose(f.flatness, [0.5, 1.0])
    np.testing.assert_allclose(f.length_frac, [0.5, 0.5])
    scaled, _ = profile_regions([(1.0, 0.2, 0.1), (1.0, 0.4, 0.4)])
    g = region_features(scaled, 2.0)
    np.testing.assert_allclose(g.width_to_length, f.width_to_length)


def test_segmentation_finds_the_boundary_in_either_direction():
    regions, length = profile_regions([(0.05, 0.01, 0.01)] * 3 + [(0.05, 0.05, 0.05)] * 2)
    priors = [{"width_rel": (0.0, 0.4)}, {"width_rel": (0.8, 1.0)}]
    seg = segment_regions(region_features(regions, length), priors)
    np.testing.assert_array_equal(seg.labels, [0, 0, 0, 1, 1])
    assert seg.score == pytest.approx(0.0)
    rev = segment_regions(region_features(regions[::-1], length), priors)
    np.testing.assert_array_equal(rev.labels, [0, 0, 0, 1, 1])  # sorted along the axis either way


def test_contradicting_evidence_lowers_confidence():
    clear, length = profile_regions([(0.05, 0.01, 0.01)] * 3 + [(0.05, 0.05, 0.05)] * 2)
    mixed, _ = profile_regions([(0.05, 0.01, 0.01), (0.05, 0.05, 0.05), (0.05, 0.01, 0.01), (0.05, 0.05, 0.05),
                                (0.05, 0.05, 0.05)])
    priors = [{"width_rel": (0.0, 0.4)}, {"width_rel": (0.8, 1.0)}]
    a = segment_regions(region_features(clear, length), priors)
    b = segment_regions(region_features(mixed, length), priors)
    assert b.score < a.score
    assert b.confidence.min() < a.confidence.min()


def test_unordered_parts_try_every_order():
    regions, length = profile_regions([(0.05, 0.05, 0.05)] + [(0.05, 0.01, 0.01)] * 2 + [(0.05, 0.03, 0.002)])
    priors = [{"width_rel": (0.0, 0.3)}, {"width_rel": (0.8, 1.0)}, {"flatness": (0.0, 0.2)}]
    ordered = segment_regions(region_features(regions, length), priors, ordered=True)
    free = segment_regions(region_features(regions, length), priors, ordered=False)
    np.testing.assert_array_equal(free.labels, [1, 0, 0, 2])
    assert free.score > ordered.score


def test_part_centres_weight_by_point_count():
    regions, _ = profile_regions([(0.1, 0.02, 0.02), (0.1, 0.06, 0.06), (0.1, 0.06, 0.06)])
    centres = part_centres(regions, {0: "handle", 1: "head", 2: "head"})
    np.testing.assert_allclose(centres["handle"], regions[0].centre_world)
    np.testing.assert_allclose(centres["head"], (regions[1].centre_world + regions[2].centre_world) / 2)
    weighted = part_centres(regions, {0: "handle", 1: "handle", 2: "unknown"})
    n0, n1 = len(regions[0].point_indices), len(regions[1].point_indices)
    want = (n0 * regions[0].centre_world + n1 * regions[1].centre_world) / (n0 + n1)
    np.testing.assert_allclose(weighted["handle"], want)
    assert set(weighted) == {"handle"}


def _brute_force(features, priors, orders):
    """Every contiguous segmentation enumerated: best score and max-marginals (reference)."""
    n, k = len(features.order), len(priors)
    ll = region_log_likelihood(features, priors)
    best, marginal = -np.inf, np.full((n, k), -np.inf)
    for perm in orders:
        for cuts in itertools.combinations_with_replacement(range(n + 1), k - 1):
            bounds = (0, *cuts, n)
            score, spans = 0.0, []
            for j, part in enumerate(perm):
                s, e = bounds[j], bounds[j + 1]
                if s == e:
                    score -= MISSING_PART_COST
                    continue
                score += ll[s:e, part].sum()
                if "length_frac" in priors[part]:
                    score += float(range_log_likelihood(features.length_frac[s:e].sum(), *priors[part]["length_frac"]))
                spans.append((s, e, part))
            for s, e, part in spans:
                marginal[s:e, part] = np.maximum(marginal[s:e, part], score)
            best = max(best, score)
    return best, marginal


@pytest.mark.parametrize("seed", range(6))
def test_dynamic_programme_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(2, 8)), int(rng.integers(1, 4))
    profile = [(rng.uniform(0.01, 0.05), rng.uniform(0.005, 0.08), rng.uniform(0.002, 0.05)) for _ in range(n)]
    regions, length = profile_regions(profile)
    features = region_features(regions, length)
    priors = []
    for _ in range(k):
        lo = rng.uniform(0, 0.7)
        priors.append({"width_rel": (lo, lo + 0.3), "length_frac": (0.1, rng.uniform(0.3, 0.9))})
    for ordered in (True, False):
        seg = segment_regions(features, priors, ordered=ordered)
        base = list(range(k))
        orders = [base, base[::-1]] if ordered else list(itertools.permutations(base))
        best, marginal = _brute_force(features, priors, orders)
        assert seg.score == pytest.approx(best)
        labelled = marginal[np.arange(n), seg.labels]
        np.testing.assert_allclose(labelled, best)  # the best labelling is consistent with the best score
        shifted = np.exp(marginal - marginal.max(axis=1, keepdims=True))
        want = shifted[np.arange(n), seg.labels] / shifted.sum(axis=1) * np.exp(best / n)
        np.testing.assert_allclose(seg.confidence, np.clip(want, 0, 1))


def test_many_regions_and_parts_stay_fast():
    regions, length = profile_regions([(0.01, 0.01 + 0.001 * i, 0.01) for i in range(64)])
    priors = [{"width_rel": (i / 8, (i + 1) / 8)} for i in range(8)]
    seg = segment_regions(region_features(regions, length), priors)  # 8 parts, 64 regions: a DP, not 10^8 splits
    assert (np.diff(seg.labels) >= 0).all() or (np.diff(seg.labels) <= 0).all()


def test_a_side_region_is_another_part_than_the_slabs_it_sticks_out_of():
    """An upright mug: five body slabs along the table normal and the handle on their side. The chain
    names the slabs; the side region gets the other part even where its shape fits no prior."""
    slabs, length = profile_regions([(0.018, 0.08, 0.075)] * 5)
    handle = slabs[2].model_copy(update={"index": 5, "side": True, "axial_start_m": -0.03, "axial_end_m": 0.03,
                                         "width_m": 0.03, "thickness_m": 0.025, "off_axis_m": 0.05})
    priors = [{"flatness": (0.0, 0.45), "width_rel": (0.3, 1.0), "length_frac": (0.12, 0.4)},  # handle
              {"flatness": (0.55, 1.0), "width_rel": (0.8, 1.0), "length_frac": (0.6, 0.88)}]  # body
    features = region_features([*slabs, handle], length)
    row = np.argsort(features.order)  # row[i]: region i's row among the sorted features
    np.testing.assert_array_equal(features.side[row], [False] * 5 + [True])
    np.testing.assert_allclose(features.length_frac[row[:5]], 0.2)  # the side region is not in the axis's length
    seg = segment_regions(features, priors)
    np.testing.assert_array_equal(seg.labels[row], [1, 1, 1, 1, 1, 0])
    assert 0 < seg.confidence[row[5]] == pytest.approx(seg.confidence[row[2]])
    # without the side flag the same numbers go into the chain and the handle is lost among the slabs
    flat = segment_regions(region_features([*slabs, handle.model_copy(update={"side": False})], length), priors)
    assert 0 not in flat.labels
