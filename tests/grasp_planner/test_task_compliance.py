"""Known answers for the planner's honest outcome: tools whose person's part lies next to a low,
awkward working end (a wrench's C-shaped head lying flat, a spatula's blade rising from the table to
its neck, a flashlight standing on its head) get a grasp that keeps the hand off that part and the
fingers off the table; a shape with no such grasp gets ``task_compliant`` false and the least-bad
compromise, never a silent grasp on the part."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.gripper import FRANKA_HAND, box_corners
from services.grasp_planner.planning import GraspPlan, GraspQuery, PlannerConfig, plan_grasps
from services.grasp_planner.selection import rank
from services.grasp_planner.synthetic import (
    PartsCloud,
    flat_spatula_cloud,
    flat_wrench_cloud,
    standing_flashlight_cloud,
)
from tests.grasp_planner.conftest import TABLE

HANDLE = 0  # the part the person holds in every scene below


def plan_for_the_person(tool: PartsCloud, scorer, kin) -> GraspPlan:
    c = tool.cloud
    area = tool.part == HANDLE
    return plan_grasps(GraspQuery(c.points, c.normals, area.astype(np.float32), area, c.camera_position, table=TABLE),
                       scorer=scorer, kin=kin, config=PlannerConfig(top_k=5))


def held(tool: PartsCloud, plan: GraspPlan, k: int = 0) -> tuple[int, int]:
    """Samples of the whole surface (the unseen side too) between the pads: (working end, person's part)."""
    inside = FRANKA_HAND.closing_region(tool.surface, plan.T_world_grasp[k], float(plan.width_m[k]))
    return int((inside & (tool.surface_part != HANDLE)).sum()), int((inside & (tool.surface_part == HANDLE)).sum())


def lowest_corner_m(plan: GraspPlan, k: int = 0) -> float:
    T = plan.T_world_grasp[k]
    corners = box_corners(FRANKA_HAND.boxes(plan.width_m[k:k + 1])).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    return float(corners[:, 2].min())


@pytest.mark.parametrize("tool", [
    pytest.param(lambda: flat_wrench_cloud(yaw_rad=0.0), id="flat wrench"),
    pytest.param(lambda: flat_wrench_cloud(yaw_rad=2.0, jaw_m=0.016, seed=1), id="flat wrench turned"),
    pytest.param(lambda: flat_spatula_cloud(yaw_rad=0.0), id="flat spatula"),
    pytest.param(lambda: flat_spatula_cloud(yaw_rad=-1.0, neck_height_m=0.02, seed=1), id="flat spatula turned"),
    pytest.param(lambda: standing_flashlight_cloud(), id="standing flashlight"),
])
def test_the_working_end_is_taken_and_the_persons_part_left_free(tool, scorer, kin):
    tool = tool()
    plan = plan_for_the_person(tool, scorer, kin)
    assert plan.task_compliant and plan.human_overlap[0] == 0
    working_end, persons_part = held(tool, plan)
    assert working_end >= 10 and persons_part == 0
    assert lowest_corner_m(plan) >= 0.001 - 1e-9  # the fingers clear the table


def test_a_shallow_pinch_holds_a_low_head_by_its_top_and_scores_the_smaller_contact(scorer, kin):
    """The wrench's 1.3 cm head: besides the grasps down to the table, pinches with the fingertips
    1 cm and 6 mm below its top; their quality is lower (less of the pads touches)."""
    tool = flat_wrench_cloud()
    c = tool.cloud
    from services.grasp_planner.antipodal import sample_grasps
    from tests.grasp_planner.conftest import scene_of

    cands = sample_grasps(scene_of(c)).candidates
    tips = cands.T_world_grasp[:, 2, 3] - FRANKA_HAND.tip_z_m
    top_down = np.isfinite(cands.grip_m)  # the top-down generator knows how far up the pads the part reaches
    assert np.all(cands.T_world_grasp[top_down, 2, 2] < -0.999)
    shallow = top_down & (tips > 0.002)
    assert shallow.any() and np.all(cands.grip_m[shallow] < 0.012)
    assert (top_down & (tips < 0.002)).any()  # and the grasps down to the table
    # the same grasps scored as if the part reached 1 cm up the pads, and not at all
    from dataclasses import replace

    sub = cands.take(np.nonzero(shallow)[0])
    q = scorer.score(scene_of(c), sub)
    q_full = scorer.score(scene_of(c), replace(sub, grip_m=np.full(len(sub), 0.01)))
    q_none = scorer.score(scene_of(c), replace(sub, grip_m=np.zeros(len(sub))))
    assert np.allclose(q, q_full * (0.5 + 0.5 * sub.grip_m / 0.01)) and np.allclose(q_none, q_full / 2)
    assert np.allclose(scorer.score(scene_of(c), replace(sub, grip_m=np.full(len(sub), np.nan))), q_full)


def test_a_head_too_short_for_the_hand_is_not_task_compliant_and_offers_the_least_overlap(scorer, kin):
    """Standing on a 3 cm head, the flashlight cannot be taken by it: a level hand's palm needs its
    centre 3.5 cm above the table, and every other grasp closes on the body. The plan says so and
    offers the compromises, least overlap first."""
    tool = standing_flashlight_cloud(head_height_m=0.03)
    plan = plan_for_the_person(tool, scorer, kin)
    assert len(plan.width_m) > 0 and not plan.task_compliant
    assert plan.human_overlap[0] > 0 and np.all(np.diff(plan.human_overlap) >= 0)
    assert held(tool, plan)[1] > 0  # it does hold the person's part: hence the honest answer


def test_no_grasp_at_all_is_not_task_compliant(scorer, kin):
    tool = standing_flashlight_cloud(head_height_m=0.03)
    c = tool.cloud
    far = c.points + np.array([3.0, 0.0, 0.0])  # out of the arm's reach
    area = tool.part == HANDLE
    shift = np.array([3.0, 0.0, 0.0])
    plan = plan_grasps(GraspQuery(far, c.normals, area.astype(np.float32), area, c.camera_position + shift,
                                  table=TABLE), scorer=scorer, kin=kin, config=PlannerConfig(top_k=3, max_ik_checks=3))
    assert len(plan.width_m) == 0 and plan.n_unreachable == 3 and not plan.task_compliant


def test_the_compromise_tier_ranks_least_overlap_then_farthest_from_the_area():
    J = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    tiers = np.array([3, 3, 3, 1, 3])
    overlap = np.array([5, 2, 2, 0, 9])
    d_human = np.array([0.9, 0.2, 0.6, 0.1, 1.0])
    # the free grasp first; then 2 points of overlap, the farther (index 2) first; then 5; then 9
    assert rank(J, tiers, overlap, d_human).tolist() == [3, 2, 1, 0, 4]
