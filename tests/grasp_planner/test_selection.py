"""Eq. 1 terms and ranking with known answers; scorers and their registry."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.frames import GraspCandidates, ObservedScene
from services.grasp_planner.planning import GraspQuery, PlannerConfig, plan_grasps
from services.grasp_planner.scorers import SCORERS, AnalyticScorer, ScorerUnavailable, make_scorer
from services.grasp_planner.selection import (
    Weights,
    contact_tiers,
    flip_about_approach,
    human_terms,
    legged_feasibility,
    objective,
    rank,
    select_distinct,
)
from services.grasp_planner.synthetic import box_cloud
from tests.grasp_planner.conftest import TABLE


def top_down(x: float, y: float = 0.0, z: float = 0.02) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


# a 30 cm rod of points along x; the person holds its first 5 cm
ROD = np.stack([np.linspace(0.0, 0.3, 301), np.zeros(301), np.full(301, 0.02)], axis=1)
AREA = ROD[:, 0] < 0.05
HEAT = AREA.astype(float)


def test_equal_overlap_and_quality_the_farther_grasp_wins():
    T = np.stack([top_down(0.15), top_down(0.27)])
    s_heat, d_human = human_terms(T, np.full(2, 0.03), ROD, HEAT, AREA)
    assert np.allclose(s_heat, 0.0)
    centre, extent = 0.0245, 0.3  # mean of x = 0, 1, ..., 49 mm
    assert np.allclose(d_human, [(0.15 - centre) / extent, (0.27 - centre) / extent])
    J = objective(s_heat, d_human, np.array([0.8, 0.8]))
    assert rank(J).tolist() == [1, 0]


def test_a_grasp_touching_the_human_area_loses_to_one_that_does_not():
    T = np.stack([top_down(0.03), top_down(0.2)])
    q = np.array([0.9, 0.85])  # the touching one is even a little better
    s_heat, d_human = human_terms(T, np.full(2, 0.03), ROD, HEAT, AREA)
    assert s_heat[0] > 0.5 and s_heat[1] == 0.0
    J = objective(s_heat, d_human, q, Weights())
    assert rank(J)[0] == 1
    assert np.isclose(J[1], 0.05 * (1 - d_human[1]) + 0.15)


def test_s_heat_is_the_heat_weighted_fraction_inside_the_hand():
    pts = np.array([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.2, 0.0, 0.0], [0.21, 0.0, 0.0]])
    area = np.ones(4, bool)
    heat = np.array([1.0, 1.0, 0.5, 0.5])
    s_heat, _ = human_terms(top_down(0.0, z=0.0)[None], np.array([0.03]), pts, heat, area, pad_m=0.0)
    assert np.isclose(s_heat[0], 2.0 / 3.0)
    # no human area at all: nothing to avoid, every grasp is as far as can be
    s0, d0 = human_terms(top_down(0.0)[None], np.array([0.03]), pts, heat, np.zeros(4, bool))
    assert s0[0] == 0.0 and d0[0] == 1.0


def test_legged_feasibility_is_angular_deviation_with_gripper_symmetry():
    ee = top_down(0.3)
    quarter = top_down(0.3)
    quarter[:3, :3] = quarter[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T = np.stack([top_down(0.1), flip_about_approach(top_down(0.1)), quarter])
    feas, chosen = legged_feasibility(T, ee)
    assert np.allclose(feas, [1.0, 1.0, 0.5])
    assert np.allclose(chosen[1, :3, :3], ee[:3, :3])


def test_select_distinct_drops_duplicates_and_counts_refusals():
    T = np.stack([top_down(0.1), top_down(0.102), flip_about_approach(top_down(0.1)), top_down(0.2),
                  top_down(0.3)])
    sel = select_distinct(T, np.arange(5), 10)
    assert sel.kept == [0, 3, 4]
    sel = select_distinct(T, np.arange(5), 10, accept=lambda i: i != 0)
    assert sel.kept == [1, 3, 4] and sel.n_checked == 4 and sel.n_refused == 1


def candidates(width, full, approach_normal):
    n = len(width)
    T = np.tile(top_down(0.0), (n, 1, 1))
    return GraspCandidates(T, np.asarray(width, float), np.asarray(full, bool), np.asarray(approach_normal, float),
                           np.zeros((n, 3)))


def test_analytic_quality_known_answers():
    up = [0.0, 0.0, 1.0]
    c = candidates([0.05, 0.05, 0.075, 0.05], [True, False, True, True], [up, up, up, [0.0, 1.0, 0.0]])
    scene = ObservedScene(np.zeros((1, 3)), np.array([up]), np.zeros(3))
    assert np.allclose(AnalyticScorer().score(scene, c), [1.0, 0.5, 0.75, 0.0])


class WidestFirst:
    """A scorer of its own: prefers the widest grasp (stands in for a learned plug-in)."""

    name = "widest"

    def score(self, scene, candidates):
        return candidates.width_m / 0.08


def test_scorer_registry_and_plug_in_slot(kin):
    assert "analytic" in SCORERS.names()
    with pytest.raises(KeyError, match="no grasp scorer"):
        make_scorer("no-such-scorer")
    SCORERS.register("widest", WidestFirst)
    assert "widest" in SCORERS.names()
    cloud = box_cloud((0.06, 0.04, 0.10))
    n = len(cloud.points)
    args = (cloud.points, cloud.normals, np.zeros(n, np.float32), np.zeros(n, bool), cloud.camera_position)
    query, top3 = GraspQuery(*args, table=TABLE), PlannerConfig(top_k=3)
    default = plan_grasps(query, scorer=make_scorer("analytic"), kin=kin, config=top3)
    widest = plan_grasps(query, scorer=make_scorer("widest"), kin=kin, config=top3)
    assert default.width_m[0] < 0.065  # the analytic score keeps headroom: across the 4 cm side
    assert widest.width_m[0] > 0.075  # the plug-in's own ranking: across the 6 cm side


def test_legged_platform_prefers_grasps_aligned_with_the_current_hand(scorer):
    cloud = box_cloud((0.06, 0.04, 0.10))
    n = len(cloud.points)
    args = (cloud.points, cloud.normals, np.zeros(n, np.float32), np.zeros(n, bool), cloud.camera_position)
    ee_down = top_down(0.4, z=0.3)
    top5 = PlannerConfig(top_k=5)
    plan = plan_grasps(GraspQuery(*args, table=TABLE, platform="legged", T_world_ee=ee_down), scorer=scorer,
                       config=top5)
    assert plan.q_grasp is None and plan.n_ik_checked == 0
    assert plan.T_world_grasp[0, 2, 2] < -0.95  # from above, like the hand now
    feasibility, _ = legged_feasibility(plan.T_world_grasp, ee_down)
    assert np.all(plan.q <= feasibility + 1e-12)  # quality x feasibility
    side = np.eye(4)
    side[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach along +x
    sideways = plan_grasps(GraspQuery(*args, table=TABLE, platform="legged", T_world_ee=side), scorer=scorer,
                           config=top5)
    assert sideways.T_world_grasp[0, 0, 2] > plan.T_world_grasp[0, 0, 2]



def needs_weights(weights_path: str = "/nonexistent/edge_grasp.pt"):
    """A plug-in factory whose weights are absent here."""
    raise ScorerUnavailable(f"no weights at {weights_path}")


def test_installed_plug_ins_are_found_by_entry_point_and_loaded_only_when_present(tmp_path, monkeypatch):
    dist = tmp_path / "aft_fake_scorers-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: aft-fake-scorers\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[aft_handover.grasp_scorers]\n"
        "widest_plugin = tests.grasp_planner.test_selection:WidestFirst\n"
        "edge_grasp_fake = tests.grasp_planner.test_selection:needs_weights\n"
        "broken = no_such_module_anywhere:make\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert {"widest_plugin", "edge_grasp_fake", "broken"} <= set(SCORERS.names())
    assert make_scorer("widest_plugin").name == "widest"
    with pytest.raises(ScorerUnavailable, match="no weights"):
        make_scorer("edge_grasp_fake")
    with pytest.raises(ScorerUnavailable, match="cannot be imported"):
        make_scorer("broken")


def test_free_first_ranks_every_grasp_of_a_lower_tier_first():
    J = np.array([0.2, 0.9, 0.3, 1.2, 0.5])  # grasp 0 is Eq. 1's best, but it touches the human area
    tiers = np.array([2, 1, 2, 0, 1])
    assert rank(J, tiers).tolist() == [3, 4, 1, 0, 2]
    assert rank(J).tolist() == [0, 2, 4, 1, 3]


def test_contact_tiers_clear_by_the_clearance_then_untouched_then_touching():
    # the hand reaches 11 mm either side of its centre along the rod, + 1 cm pad for s_heat;
    # the person holds x < 5 cm
    x = [0.03, 0.065, 0.075, 0.09, 0.2]
    T = np.stack([top_down(v) for v in x])
    width = np.full(len(x), 0.03)
    s_heat, _ = human_terms(T, width, ROD, HEAT, AREA)
    assert contact_tiers(T, width, ROD, AREA, s_heat, 0.02).tolist() == [2, 2, 1, 0, 0]
    assert contact_tiers(T, width, ROD, AREA, s_heat, 0.0).tolist() == [2, 2, 0, 0, 0]
    assert contact_tiers(T, width, ROD, np.zeros(len(ROD), bool), np.zeros(len(x)), 0.02).tolist() == [0] * 5


def test_free_first_keeps_a_free_grasp_of_poor_quality_over_a_slight_touch():
    T = np.stack([top_down(0.03), top_down(0.2)])
    _, d_human = human_terms(T, np.full(2, 0.03), ROD, HEAT, AREA)
    s_heat = np.array([0.02, 0.0])  # a graze of 2 % of the area
    q = np.array([0.95, 0.5])
    J = objective(s_heat, d_human, q)
    assert rank(J)[0] == 0  # Eq. 1 alone trades the graze for quality
    assert rank(J, (s_heat > 0).astype(int))[0] == 1
