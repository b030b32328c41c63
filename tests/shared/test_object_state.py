"""Object-state checks on known answers: tilt, pointing angle, margins; the reasoner's
constraints made concrete for a grasp."""

from __future__ import annotations

import numpy as np

from shared.geometry import axis_angle
from shared.object_state import (
    held_object,
    margin_deg,
    pointing_angle_deg,
    pose_constraints,
    tilt_deg,
    worst_margin_deg,
)
from shared.wire.bridge import HeldObject, PoseConstraint
from shared.wire.reasoner import ObjectConstraint


def pose(R: np.ndarray, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_tilt_known_answers() -> None:
    up = np.array([0.0, 0.0, 1.0])
    assert tilt_deg(np.eye(4), up) == 0.0
    assert np.isclose(tilt_deg(pose(axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(30))), up), 30.0)
    assert np.isclose(tilt_deg(pose(axis_angle(np.array([0.0, 0.0, 1.0]), 1.0)), up), 0.0)  # a yaw keeps it upright
    # a top grasp (gripper z down): the object's up is -z in the gripper
    assert tilt_deg(pose(np.diag([1.0, -1.0, -1.0])), np.array([0.0, 0.0, -1.0])) == 0.0


def test_pointing_angle_known_answers() -> None:
    blade = np.array([1.0, 0.0, 0.0])
    centre = np.zeros(3)
    assert np.isclose(pointing_angle_deg(np.eye(4), blade, centre, np.array([1.0, 0.0, 0.0])), 0.0)
    assert np.isclose(pointing_angle_deg(np.eye(4), blade, centre, np.array([-1.0, 0.0, 0.0])), 180.0)
    assert np.isclose(pointing_angle_deg(np.eye(4), blade, centre, np.array([1.0, 1.0, 0.0])), 45.0)
    # the person's direction is taken from the object's centre, where the gripper holds it
    assert np.isclose(pointing_angle_deg(pose(np.eye(3), (0.0, -1.0, 0.0)), blade, centre,
                                         np.array([0.0, 0.0, 0.0])), 90.0)


def test_margins_and_the_worst_one() -> None:
    held = HeldObject(centre_grip=np.zeros(3))
    upright = PoseConstraint(kind="upright", bound_deg=15.0, axis_grip=np.array([0.0, 0.0, 1.0]))
    away = PoseConstraint(kind="point_away", bound_deg=60.0, axis_grip=np.array([1.0, 0.0, 0.0]), part="blade")
    tilted = pose(axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(20)))
    assert np.isclose(margin_deg(tilted, upright, held, None), -5.0)
    assert margin_deg(np.eye(4), away, held, None) == float("inf")  # nobody to point at
    assert np.isclose(margin_deg(np.eye(4), away, held, np.array([0.0, 1.0, 0.0])), 30.0)
    worst, which = worst_margin_deg([np.eye(4), tilted], [upright, away], held, np.array([0.0, 1.0, 0.0]))
    assert np.isclose(worst, -5.0) and which == "upright"


def test_pose_constraints_for_a_top_grasp() -> None:
    T = pose(np.diag([1.0, -1.0, -1.0]), (0.4, 0.0, 0.2))
    centre = np.array([0.4, 0.0, 0.15])
    made, missing = pose_constraints(
        [ObjectConstraint(kind="upright", bound_deg=15.0, part="body"),
         ObjectConstraint(kind="point_away", bound_deg=60.0, part="blade"),
         ObjectConstraint(kind="point_away", bound_deg=60.0, part="tines")],
        T, centre, {"blade": centre + np.array([0.0, 0.07, 0.0])})
    assert [c.kind for c in made] == ["upright", "point_away"]
    assert np.allclose(made[0].axis_grip, [0.0, 0.0, -1.0])  # world up seen from a gripper pointing down
    assert np.allclose(made[1].axis_grip, [0.0, -1.0, 0.0])  # world +y is the gripper's -y
    assert missing == ["point_away tines: the part was not located on the object"]


def test_held_object_in_the_gripper_frame() -> None:
    T = pose(np.diag([1.0, -1.0, -1.0]), (0.4, 0.0, 0.2))  # pointing down at (0.4, 0, 0.2)
    points = np.array([[0.4, 0.0, 0.1], [0.4, 0.0, 0.14], [0.4, 0.1, 0.12]])
    held = held_object(T, points, np.array([False, False, True]))
    assert np.allclose(held.centre_grip, [0.0, -0.1 / 3, 0.08])
    assert held.human_area_grip is not None and np.allclose(held.human_area_grip, [0.0, -0.1, 0.08])
    assert held_object(T, points, np.zeros(3, dtype=bool)).human_area_grip is None
