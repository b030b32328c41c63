"""Choosing the queried object among candidate clusters by size, shape and colour."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.candidates import choose, colour_name, range_penalty, shape_prior
from shared.wire.perception import Candidate


def _candidate(index: int, length: float, width: float, height: float, rgb: list[float], n_pixels: int = 5000):
    return Candidate(index=index, n_pixels=n_pixels, length_m=length, width_m=width, height_m=height,
                     centroid_world=np.zeros(3), mean_rgb=rgb, colour_name=colour_name(rgb), bbox_xyxy=[0, 0, 1, 1])


MUG = _candidate(0, 0.11, 0.08, 0.10, [0.1, 0.2, 0.8])
HAMMER = _candidate(1, 0.30, 0.10, 0.035, [0.8, 0.1, 0.1], n_pixels=9000)
RED_MUG = _candidate(2, 0.11, 0.08, 0.10, [0.85, 0.1, 0.12])


@pytest.mark.parametrize(("rgb", "name"), [([0.9, 0.1, 0.1], "red"), ([0.1, 0.2, 0.8], "blue"),
                                           ([0.1, 0.7, 0.2], "green"), ([0.05, 0.05, 0.05], "black"),
                                           ([0.9, 0.9, 0.88], "white"), ([0.5, 0.5, 0.52], "grey")])
def test_colour_names(rgb, name):
    assert colour_name(rgb) == name


def test_shape_prior_finds_the_class_in_a_phrase():
    assert shape_prior("Frying pan")[0] == "pan"
    assert shape_prior("wine_glass")[0] == "wine glass"
    assert shape_prior("the hammers")[0] == "hammer"
    assert shape_prior("gizmo") is None


def test_size_and_shape_pick_the_mug_and_the_hammer():
    mug = choose([HAMMER, MUG], "mug")
    assert mug.chosen == 1 and not mug.ambiguous and "mug" in mug.reason
    hammer = choose([HAMMER, MUG], "hammer")
    assert hammer.chosen == 0 and not hammer.ambiguous


def test_colour_tells_two_mugs_apart():
    assert choose([MUG, RED_MUG], "mug", "pass me the red one").chosen == 1
    assert choose([MUG, RED_MUG], "blue mug").chosen == 0
    same = choose([MUG, RED_MUG], "mug")
    assert same.ambiguous and "barely" in same.reason


def test_no_cue_picks_the_largest_and_says_so():
    choice = choose([MUG, HAMMER], "gizmo")
    assert choice.chosen == 1 and choice.ambiguous and "no size or colour cue" in choice.reason


def test_single_candidate_is_not_ambiguous():
    choice = choose([MUG], "gizmo")
    assert choice.chosen == 0 and not choice.ambiguous and "only" in choice.reason


def test_range_penalty_known_values():
    assert range_penalty(0.1, (0.05, 0.2)) == pytest.approx(0.0)  # the geometric middle
    assert range_penalty(0.2, (0.05, 0.2)) == pytest.approx(0.5)
    assert range_penalty(0.05, (0.05, 0.2)) == pytest.approx(0.5)
    assert range_penalty(0.4, (0.05, 0.2)) == pytest.approx(1.5)  # a factor of two beyond
    assert range_penalty(0.0, (0.05, 0.2)) > 10
