"""The handover pose turns the held object so its human-grasp area faces the person."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.checks import PlannerInputError
from services.grasp_planner.handover import (
    handover_pose,
    human_area_centre,
    legged_target,
)
from services.grasp_planner.synthetic import box_cloud
from shared.errors import ErrorCode
from shared.object_state import WORLD_UP, tilt_deg
from shared.wire.bridge import PoseConstraint

# a 6 x 4 x 10 cm box held from above at its top; the person will hold its lower half
CLOUD = box_cloud((0.06, 0.04, 0.10), n_points=800)
POINTS = CLOUD.points.astype(float)
AREA = POINTS[:, 2] < 0.05
GRASP = np.eye(4)
GRASP[:3, :3] = np.diag([1.0, -1.0, -1.0])
GRASP[:3, 3] = [0.5, 0.0, 0.085]


def moved(delta: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ delta[:3, :3].T + delta[:3, 3]


@pytest.mark.parametrize("axis", [[1.0, 0.0, 0.0], [0.6, 0.8, 0.0]])
def test_fixed_base_points_the_human_area_at_the_person(kin, axis):
    spot = np.array([0.5, 0.0, 0.45])
    pose = handover_pose(GRASP, POINTS, human_area_centre(POINTS, AREA, None), spot, np.array(axis), kin=kin)
    assert pose.reachable
    after = moved(pose.T_world_object_delta, POINTS)
    facing = after[AREA].mean(axis=0) - after.mean(axis=0)
    assert facing @ np.asarray(axis) / np.linalg.norm(facing) > 0.999
    assert np.allclose(after.mean(axis=0), spot, atol=1e-9)
    assert pose.facing_error_deg < 0.1
    # the object moved with the gripper: same pose relative to it
    assert np.allclose(pose.T_world_object_delta @ GRASP, pose.T_world_grasp)
    assert np.allclose(kin.fk(pose.q)[:3, 3], pose.T_world_grasp[:3, 3], atol=1e-3)


def test_legged_faces_the_detected_palm():
    palm = np.array([0.9, 0.3, 0.9])
    ee = np.array([0.4, 0.0, 0.6])
    position, direction = legged_target(palm, ee, 0.12)
    assert np.isclose(np.linalg.norm(palm - position), 0.12)
    pose = handover_pose(GRASP, POINTS, human_area_centre(POINTS, AREA, None), position, direction)
    assert pose.reachable is None and pose.q is None
    after = moved(pose.T_world_object_delta, POINTS)
    to_palm = palm - after.mean(axis=0)
    facing = after[AREA].mean(axis=0) - after.mean(axis=0)
    assert facing @ to_palm / np.linalg.norm(facing) / np.linalg.norm(to_palm) > 0.999


@pytest.mark.parametrize("centre", ["none marked", "at the object centre"])
def test_without_a_human_area_to_face_the_side_away_from_the_hand_faces_the_person(kin, centre):
    human = None if centre == "none marked" else POINTS.mean(axis=0)
    assert human_area_centre(POINTS, np.zeros(len(POINTS), bool), None) is None
    spot, axis = np.array([0.5, 0.0, 0.45]), np.array([1.0, 0.0, 0.0])
    pose = handover_pose(GRASP, POINTS, human, spot, axis, kin=kin)
    assert pose.faces == "away_from_grasp" and pose.reachable
    after = moved(pose.T_world_object_delta, POINTS)
    away = after.mean(axis=0) - pose.T_world_grasp[:3, 3]  # hand -> object centre, at handover
    assert away @ axis / np.linalg.norm(away) > 0.999
    assert handover_pose(GRASP, POINTS, POINTS[AREA].mean(axis=0), spot, axis).faces == "human_area"


def test_handover_input_errors():
    at_centre = GRASP.copy()
    at_centre[:3, 3] = POINTS.mean(axis=0)
    with pytest.raises(PlannerInputError) as err:
        handover_pose(at_centre, POINTS, POINTS.mean(axis=0), np.zeros(3), np.array([1.0, 0, 0]))
    assert err.value.code == ErrorCode.ZERO_VECTOR
    bad = GRASP.copy()
    bad[:3, :3] *= 1.1
    with pytest.raises(PlannerInputError) as err:
        handover_pose(bad, POINTS, POINTS[0], np.zeros(3), np.array([1.0, 0, 0]))
    assert err.value.code == ErrorCode.INVALID_POSE
    with pytest.raises(PlannerInputError) as err:
        human_area_centre(POINTS, AREA[:-1], None)
    assert err.value.code == ErrorCode.LENGTH_MISMATCH


def _upright(bound_deg: float = 15.0) -> PoseConstraint:
    """Keep the box (grasped from above by GRASP) upright: its up is the world's up at the grasp."""
    return PoseConstraint(kind="upright", bound_deg=bound_deg, axis_grip=GRASP[:3, :3].T @ WORLD_UP)


def test_an_upright_constraint_keeps_the_object_level_while_it_still_faces_the_person(kin):
    side = POINTS[:, 0] < POINTS[:, 0].mean() - 0.02  # the back side: it turns half round to face +x
    spot, axis = np.array([0.5, 0.0, 0.45]), np.array([1.0, 0.0, 0.0])
    free = handover_pose(GRASP, POINTS, human_area_centre(POINTS, side, None), spot, axis, kin=kin)
    kept = handover_pose(GRASP, POINTS, human_area_centre(POINTS, side, None), spot, axis, kin=kin,
                         constraints=[_upright()])
    up_grip = GRASP[:3, :3].T @ WORLD_UP
    assert tilt_deg(free.T_world_grasp, up_grip) > 45  # the first reachable turn that faces it tips the box
    # the visible side's centre sits above the box's centre (its top is seen): level, it faces 22.6 deg
    # off; tipped toward the person within the bound, 9 deg less
    assert kept.reachable and 0.0 <= kept.constraint_margin_deg <= 15.0
    assert tilt_deg(kept.T_world_grasp, up_grip) == pytest.approx(13.5, abs=0.1)
    assert kept.facing_error_deg == pytest.approx(22.57 - 13.5, abs=0.1)
    assert free.constraint_margin_deg == float("inf")


def test_no_orientation_that_faces_a_part_right_below_the_object_keeps_it_upright(kin):
    below = POINTS.mean(axis=0) - [0.0, 0.0, 0.03]  # facing it sideways tips the box 90 deg
    with pytest.raises(PlannerInputError) as err:
        handover_pose(GRASP, POINTS, below, np.array([0.5, 0.0, 0.45]), np.array([1.0, 0.0, 0.0]), kin=kin,
                      constraints=[_upright()])
    assert err.value.code == ErrorCode.OBJECT_STATE and "upright" in err.value.message
