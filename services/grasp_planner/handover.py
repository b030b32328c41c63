"""Handover pose (paper 4.5): with the object held as grasped, turn it so its human-grasp area faces the person.

The object is rigid in the gripper, so its centre ``c`` and the direction ``u`` from the centre to the
human-area centre are fixed in the gripper frame. The handover orientation is the smallest rotation
that takes ``u`` onto the person direction ``d``, followed by a roll about ``d`` (which keeps the
facing exact); rolls are tried from the smallest total change of the gripper's orientation up, and
the first the Panda reaches is taken (fixed base). The gripper is then placed so the object's centre
sits at the handover position.

With object-state constraints (:mod:`shared.object_state`: a full mug kept upright, a blade kept
pointing away from the person), only orientations that keep them are tried: the rolls that do, then
the level turn (about the world's up, taking the horizontal part of ``u`` onto that of ``d``), tipped
toward ``d`` within the bound: the facing is then only as exact as ``u`` is level. None keeping them
is an ``OBJECT_STATE`` error.

Where there is no human area to face the person (the reasoner labelled no part held, or the area's
centre is the object's centre, as when the person takes a bottle by its whole body), the object's
side away from the hand faces the person instead (``u`` = grasp -> object centre): the end a person
offers when holding the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.grasp_planner.checks import PlannerInputError, check_direction, check_pose
from services.grasp_planner.kinematics import PandaKinematics
from services.grasp_planner.selection import rotation_angle
from shared.errors import ErrorCode
from shared.geometry import axis_angle, rotation_between
from shared.object_state import WORLD_UP, worst_margin_deg
from shared.wire.bridge import HeldObject, PoseConstraint

#: Default base -> person axis of the fixed base: the person stands in front (+x).
DEFAULT_PERSON_AXIS = np.array([1.0, 0.0, 0.0])
#: Shortest object-centre -> human-area-centre offset that still gives a direction to face, metres.
MIN_FACING_M = 1e-3
#: Where the person is taken to stand for ``point_away`` constraints: this far beyond the handover
#: position along the person direction, metres (an arm's length).
PERSON_BEYOND_M = 0.6
#: A direction closer than this to the vertical has no horizontal part to turn level, rad (0.5 deg).
LEVEL_MIN_RAD = np.radians(0.5)


@dataclass(frozen=True)
class HandoverPose:
    """Gripper pose at handover (4, 4), the object's rigid motion ``delta`` (p_handover = delta @ p_grasp),
    where its centre ends up, the directions, and reachability (``None`` = not checked)."""

    T_world_grasp: np.ndarray
    T_world_object_delta: np.ndarray
    object_centre: np.ndarray
    facing_direction: np.ndarray
    person_direction: np.ndarray
    facing_error_deg: float
    reachable: bool | None
    q: np.ndarray | None
    faces: Literal["human_area", "away_from_grasp"] = "human_area"
    #: How far inside the constraints the chosen pose is, deg (``inf``: none given).
    constraint_margin_deg: float = float("inf")


def human_area_centre(object_points: np.ndarray, human_area: np.ndarray | None,
                      human_centre: np.ndarray | None) -> np.ndarray | None:
    """The given centre, else the mean of the human-area points (``None`` when it marks none)."""
    if human_centre is not None:
        return np.asarray(human_centre, dtype=float)
    if human_area is None:
        raise PlannerInputError(ErrorCode.MISSING_FIELD, "give human_area or human_centre",
                                {"field": "human_area"})
    if len(human_area) != len(object_points):
        raise PlannerInputError(ErrorCode.LENGTH_MISMATCH,
                                f"human_area has {len(human_area)} entries for {len(object_points)} points",
                                {"lengths": {"object_points": len(object_points), "human_area": len(human_area)}})
    if not np.any(human_area):
        return None
    return np.asarray(object_points, dtype=float)[np.asarray(human_area, dtype=bool)].mean(axis=0)


def level_turn(u_world: np.ndarray, d: np.ndarray) -> np.ndarray | None:
    """The rotation (3, 3) about the world's up taking the horizontal part of ``u_world`` (3,) onto
    that of ``d`` (3,), both unit; ``None`` when either is within :data:`LEVEL_MIN_RAD` of vertical
    (its horizontal part is then noise, and so would the turn be)."""
    u_h, d_h = u_world - (u_world @ WORLD_UP) * WORLD_UP, d - (d @ WORLD_UP) * WORLD_UP
    if min(np.linalg.norm(u_h), np.linalg.norm(d_h)) < np.sin(LEVEL_MIN_RAD):
        return None
    return axis_angle(WORLD_UP, float(np.arctan2(np.cross(u_h, d_h) @ WORLD_UP, u_h @ d_h)))


def level_options(u_world: np.ndarray, d: np.ndarray, R: np.ndarray, bound_deg: float) -> list[np.ndarray]:
    """Orientations (3, 3) of the gripper (now ``R``) that turn the object level about the world's up
    (:func:`level_turn`) and then tip it toward facing ``d`` by up to 0.9 of ``bound_deg``, best
    facing first (none when ``u_world`` or ``d`` is vertical)."""
    turn = level_turn(u_world, d)
    if turn is None:
        return []
    tip_axis = np.cross(turn @ u_world, d)
    if np.linalg.norm(tip_axis) < 1e-9:  # already facing exactly
        return [turn @ R]
    tip_max = min(float(np.arccos(np.clip((turn @ u_world) @ d, -1.0, 1.0))), np.radians(0.9 * bound_deg))
    return [axis_angle(tip_axis, f * tip_max) @ turn @ R for f in (1.0, 0.5, 0.0)]


def handover_pose(T_world_grasp: np.ndarray, object_points: np.ndarray, human_centre: np.ndarray | None,
                  handover_position: np.ndarray, person_direction: np.ndarray, *,
                  kin: PandaKinematics | None = None, q_seed: np.ndarray | None = None,
                  n_roll: int = 24, constraints: Sequence[PoseConstraint] = ()) -> HandoverPose:
    """Gripper pose presenting the human area (centre ``human_centre`` (3,), or ``None``: the side away
    from the hand) toward ``person_direction`` with the object centre at ``handover_position``,
    keeping the ``constraints`` (made for this grasp); with ``kin`` (fixed base) the first reachable
    orientation is taken."""
    T_grasp = check_pose(T_world_grasp, "T_world_grasp")
    if len(object_points) == 0:
        raise PlannerInputError(ErrorCode.CLOUD_TOO_SMALL, "object_points is empty", {"points": 0})
    d = check_direction(person_direction, "person direction")
    R, t = T_grasp[:3, :3], T_grasp[:3, 3]
    centre = np.asarray(object_points, dtype=float).mean(axis=0)
    faces: Literal["human_area", "away_from_grasp"] = "human_area"
    u_world = np.zeros(3) if human_centre is None else np.asarray(human_centre, dtype=float) - centre
    if np.linalg.norm(u_world) < MIN_FACING_M:
        faces, u_world = "away_from_grasp", centre - t
    if np.linalg.norm(u_world) < MIN_FACING_M:
        raise PlannerInputError(ErrorCode.ZERO_VECTOR, "the human-area centre and the grasp both lie at "
                                "the object centre: no direction to face", {"field": "human_area"})
    u_world /= np.linalg.norm(u_world)
    c_grip, u_grip = R.T @ (centre - t), R.T @ u_world
    position = np.asarray(handover_position, dtype=float)
    R_face = rotation_between(u_world, d) @ R
    rolls = np.linspace(-np.pi, np.pi, n_roll, endpoint=False)
    options = [axis_angle(d, a) @ R_face for a in rolls]
    options = [options[i] for i in np.argsort([float(rotation_angle(Rn, R)) for Rn in options], kind="stable")]

    def pose(Rn: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rn, position - Rn @ c_grip
        return T

    margins = [float("inf")] * len(options)
    if constraints:
        options += level_options(u_world, d, R, min(c.bound_deg for c in constraints))
        held, person = HeldObject(centre_grip=c_grip), position + PERSON_BEYOND_M * d
        worst = [worst_margin_deg([pose(Rn)], constraints, held, person) for Rn in options]
        margins = [m for m, _ in worst]
        best, which = max(worst)
        if best < 0:
            raise PlannerInputError(ErrorCode.OBJECT_STATE, f"no handover orientation keeps the object's {which} "
                                    f"constraint (the best misses it by {-best:.1f} deg)", {"margin_deg": best})
    kept = [i for i, m in enumerate(margins) if m >= 0]
    chosen_i, reachable, q = kept[0], None, None
    if kin is not None:
        reachable = False
        for i in kept:
            res = kin.ik(pose(options[i]), q_seed)
            if res.success:
                chosen_i, reachable, q = i, True, res.q
                break
    chosen = pose(options[chosen_i])
    facing = chosen[:3, :3] @ u_grip
    delta = chosen @ np.linalg.inv(T_grasp)
    error = float(np.degrees(np.arccos(np.clip(facing @ d, -1.0, 1.0))))
    return HandoverPose(chosen, delta, chosen[:3, :3] @ c_grip + chosen[:3, 3], facing, d, error, reachable, q,
                        faces, margins[chosen_i])


def legged_target(palm_position: np.ndarray, ee_position: np.ndarray, standoff_m: float,
                  handover_position: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Legged platform: (object centre position, person direction). The object goes ``standoff_m`` in
    front of the detected palm on the side of the end effector (or at ``handover_position``) and its
    human area faces the palm."""
    palm = np.asarray(palm_position, dtype=float)
    if handover_position is not None:
        position = np.asarray(handover_position, dtype=float)
        return position, check_direction(palm - position, "palm_position - handover_position")
    d = check_direction(palm - np.asarray(ee_position, dtype=float), "palm_position - end effector")
    return palm - standoff_m * d, d
