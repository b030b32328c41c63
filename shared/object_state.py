"""Object-state constraints as geometry: what a held object must keep from lift to release.

The reasoner says it in words (:class:`shared.wire.reasoner.ObjectConstraint`: keep the mug
upright, keep the blade pointing away from the person); :func:`pose_constraints` makes them concrete
for one grasp (an axis in the gripper frame, :class:`shared.wire.bridge.PoseConstraint`), and the
checks below measure a gripper pose against them. Pure numpy; the bridge, the planner and the bench
use the same functions.

- ``upright``: :func:`tilt_deg`, the angle between the object's up (the world's up when it stood on
  the table at the grasp) and the world's up; kept while it is at most ``bound_deg``.
- ``point_away``: :func:`pointing_angle_deg`, the angle between the direction from the object's
  centre to the dangerous part and the direction from the object's centre to the person; kept while
  it is at least ``bound_deg``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from shared.wire.bridge import HeldObject, PoseConstraint
from shared.wire.reasoner import ObjectConstraint

WORLD_UP = np.array([0.0, 0.0, 1.0])


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-12 or nb < 1e-12:
        return 0.0
    return float(np.degrees(np.arccos(np.clip(float(a @ b) / (na * nb), -1.0, 1.0))))


def tilt_deg(T_world_grip: np.ndarray, up_grip: np.ndarray) -> float:
    """Angle (deg) between the object's up ``up_grip`` (3,, gripper frame) and the world's up, with
    the gripper at ``T_world_grip`` (4, 4)."""
    return _angle_deg(np.asarray(T_world_grip)[:3, :3] @ up_grip, WORLD_UP)


def pointing_angle_deg(T_world_grip: np.ndarray, axis_grip: np.ndarray, centre_grip: np.ndarray,
                       person_world: np.ndarray) -> float:
    """Angle (deg) between the part direction ``axis_grip`` (3,, gripper frame) and the direction
    from the object's centre ``centre_grip`` (3,, gripper frame) to ``person_world`` (3,)."""
    T = np.asarray(T_world_grip)
    centre_world = T[:3, :3] @ centre_grip + T[:3, 3]
    return _angle_deg(T[:3, :3] @ axis_grip, np.asarray(person_world) - centre_world)


def margin_deg(T_world_grip: np.ndarray, constraint: PoseConstraint, held: HeldObject,
               person_world: np.ndarray | None) -> float:
    """How far inside ``constraint`` the pose is, deg (negative: violated); a ``point_away``
    constraint with no known person is met (``inf``)."""
    if constraint.kind == "upright":
        return constraint.bound_deg - tilt_deg(T_world_grip, constraint.axis_grip)
    if person_world is None:
        return float("inf")
    return pointing_angle_deg(T_world_grip, constraint.axis_grip, held.centre_grip, person_world) - constraint.bound_deg


def worst_margin_deg(poses: Iterable[np.ndarray], constraints: Iterable[PoseConstraint], held: HeldObject,
                     person_world: np.ndarray | None) -> tuple[float, str]:
    """The smallest margin over ``poses`` (each (4, 4)) and ``constraints``, and which constraint it is
    (``inf, ""`` when there is none)."""
    worst, which = float("inf"), ""
    constraints = list(constraints)
    for T in poses:
        for c in constraints:
            m = margin_deg(T, c, held, person_world)
            if m < worst:
                worst, which = m, f"{c.kind} {c.part}".strip()
    return worst, which


def held_object(T_world_grasp: np.ndarray, object_points: np.ndarray, human_area: np.ndarray | None) -> HeldObject:
    """Where the object (the mean of ``object_points`` (N, 3)) and the person's part (the mean of the
    points ``human_area`` (N,) bool marks, if any) sit in the gripper grasping at ``T_world_grasp``."""
    T = np.asarray(T_world_grasp, dtype=np.float64)
    points = np.asarray(object_points, dtype=np.float64)
    area = None if human_area is None else np.asarray(human_area, dtype=bool)
    to_grip = T[:3, :3].T
    human = None if area is None or not area.any() else to_grip @ (points[area].mean(axis=0) - T[:3, 3])
    return HeldObject(centre_grip=to_grip @ (points.mean(axis=0) - T[:3, 3]), human_area_grip=human)


def pose_constraints(constraints: Iterable[ObjectConstraint], T_world_grasp: np.ndarray,
                     object_centre_world: np.ndarray, part_centres_world: Mapping[str, np.ndarray],
                     up_world: np.ndarray | None = None) -> tuple[list[PoseConstraint], list[str]]:
    """The reasoner's ``constraints`` for the grasp ``T_world_grasp`` (4, 4): ``upright`` takes
    ``up_world`` (3,, the table's normal; default the world's up) as the object's up;
    ``point_away`` takes the direction from ``object_centre_world`` (3,) to the part's centre in
    ``part_centres_world``. Returns the concrete constraints and the ones that could not be made
    concrete (``kind part: why``), which the caller reports."""
    R = np.asarray(T_world_grasp, dtype=np.float64)[:3, :3]
    up = WORLD_UP if up_world is None else np.asarray(up_world, dtype=np.float64)
    made: list[PoseConstraint] = []
    missing: list[str] = []
    for c in constraints:
        if c.kind == "upright":
            axis_world = up / np.linalg.norm(up)
        else:
            centre = part_centres_world.get(c.part or "")
            offset = None if centre is None else np.asarray(centre, dtype=np.float64) - object_centre_world
            if offset is None or np.linalg.norm(offset) < 1e-3:
                missing.append(f"{c.kind} {c.part}: the part was not located on the object")
                continue
            axis_world = offset / np.linalg.norm(offset)
        made.append(PoseConstraint(kind=c.kind, bound_deg=c.bound_deg, axis_grip=R.T @ axis_world,
                                   part=c.part or ""))
    return made, missing
