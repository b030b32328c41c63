"""Pure functions of part localisation on known answers."""

from __future__ import annotations

import numpy as np
import pytest

from services.llm_reasoner.localisation import (
    part_centres,
    range_log_likelihood,
    region_features,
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
