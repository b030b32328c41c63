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
