"""Messages of the grasp-planner service: grasps (Eq. 1), the handover pose, joint trajectories.

Conventions (used by every field below):

- World = the robot base frame: the Panda's base at the origin, z up, metres.
- ``T_world_grasp`` (4, 4) float64: origin at the centre of the closing region between the finger
  pads (the Panda's ``panda_hand_tcp``), z the approach direction (palm -> fingertips), y the
  closing direction, x = y × z; ``width_m`` is the opening to command for it.
- ``q`` in the grasp terms is the grasp quality x feasibility in [0, 1]; joint configurations are
  ``q_*`` (7,) float64 rad, Panda joints 1..7.

Error codes are members of :class:`shared.errors.ErrorCode`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel
from shared.wire.bridge import PoseConstraint, ServoPermit
from shared.wire.common import JointTrajectory, Transform, Vector3

#: (N, 3) float32 rows, world frame.
Rows3 = Annotated[np.ndarray, Array("float32", (-1, 3))]
#: A Panda arm configuration, (7,) float64 rad.
JointVector = Annotated[np.ndarray, Array("float64", (7,))]


class TablePlane(WireModel):
    """The support plane ``normal · p = offset_m`` (world); the free side is ``normal · p > offset_m``."""

    normal: Vector3 = Field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    offset_m: float = 0.0


class SelectionWeights(WireModel):
    """Weights of Eq. 1: ``J = w_heat*s_heat + w_dist*(1 - d_human) + w_feas*(1 - q)`` (paper defaults);
    ``free_first``: grasps that leave the human area untouched rank before all that touch it, those
    whose hand stays ``clearance_m`` clear of it first."""

    w_heat: float = Field(default=1.0, ge=0.0)
    w_dist: float = Field(default=0.05, ge=0.0)
    w_feas: float = Field(default=1.0, ge=0.0)
    free_first: bool = True
    clearance_m: float = Field(default=0.02, ge=0.0, le=0.1)


class PlanGraspRequest(WireModel):
    """Grasp candidates on the object's partial cloud, ranked by Eq. 1.

    ``points``/``normals`` (N, 3) float32 world, normals oriented toward the camera;
    ``human_heat`` (N,) float32 in [0, 1] and ``human_area`` (N,) bool: the transferred affordance
    (where the person will hold it); ``camera_position`` (3,) world (occlusion-aware tests);
    ``table``: the support plane (``None`` = no table); ``scene_points`` (M, 3) other obstacles.
    ``platform``: ``fixed`` (feasibility = Panda IK) or ``legged`` (feasibility = angular deviation
    from ``current_ee_pose``, required there). ``max_candidates`` bounds the sampled edges,
    ``top_k`` the ranked reply; ``seed`` makes sampling reproducible.
    """

    points: Rows3
    normals: Rows3
    human_heat: Annotated[np.ndarray, Array("float32", (-1,))]
    human_area: Annotated[np.ndarray, Array("bool", (-1,))]
    camera_position: Vector3
    table: TablePlane | None = Field(default_factory=TablePlane)
    scene_points: Rows3 | None = None
    platform: Literal["fixed", "legged"] = "fixed"
    current_ee_pose: Transform | None = None
    weights: SelectionWeights = Field(default_factory=SelectionWeights)
    max_candidates: int = Field(default=2000, ge=1, le=20000)
    top_k: int = Field(default=10, ge=1, le=200)
    seed: int = Field(default=0, ge=0)


class GraspCounts(WireModel):
    """What happened to the sampled candidates (the edges; the top-down frames, four yaws per approach
    point, each counted once per depth kept; the rim frames). ``n_rejected`` keys: approach, width,
    friction, collision, table, occlusion (a candidate counts under the first test it fails).
    ``n_ranked``: candidates
    that passed every geometric test; ``n_ik_checked`` of them were checked for reachability (in
    order of J, until ``top_k`` were found) and ``n_unreachable`` of those were dropped."""

    n_sampled: int = Field(ge=0)
    n_rejected: dict[str, int] = Field(default_factory=dict)
    n_ranked: int = Field(ge=0, default=0)
    n_ik_checked: int = Field(ge=0, default=0)
    n_unreachable: int = Field(ge=0, default=0)


class PlanGraspReply(WireModel):
    """K ranked grasps, best (the chosen one) first; K = 0 when nothing passed.

    ``T_world_grasp`` (K, 4, 4), ``width_m`` (K,); the Eq. 1 terms (K,) each: ``s_heat``,
    ``d_human``, ``q`` and ``J``; ``full_antipodal`` (K,) (``False`` = occlusion-aware half
    antipodal); fixed base: ``q_grasp`` and ``q_pregrasp`` (K, 7) IK configurations (pre-grasp 10 cm
    back along -z), ``None`` on the legged platform.

    ``task_compliant``: the chosen grasp's hand (closing region, fingers, palm) holds no point of
    the human area. When false, no reachable grasp on offer leaves the person's part free (or K = 0):
    the grasps are the best compromises, least ``human_overlap`` (K,) (human-area points inside the
    hand) first, then the farthest from the area's centre (``d_human``); a caller must not hand the
    object over as if the part were free.
    """

    T_world_grasp: Annotated[np.ndarray, Array("float64", (-1, 4, 4))]
    width_m: Annotated[np.ndarray, Array("float64", (-1,))]
    s_heat: Annotated[np.ndarray, Array("float64", (-1,))]
    d_human: Annotated[np.ndarray, Array("float64", (-1,))]
    q: Annotated[np.ndarray, Array("float64", (-1,))]
    J: Annotated[np.ndarray, Array("float64", (-1,))]
    full_antipodal: Annotated[np.ndarray, Array("bool", (-1,))]
    task_compliant: bool = True
    human_overlap: Annotated[np.ndarray, Array("int64", (-1,))] | None = None
    q_grasp: Annotated[np.ndarray, Array("float64", (-1, 7))] | None = None
    q_pregrasp: Annotated[np.ndarray, Array("float64", (-1, 7))] | None = None
    counts: GraspCounts
    scorer: str = "analytic"
    timings_ms: dict[str, float] = Field(default_factory=dict)


class PlanHandoverRequest(WireModel):
    """Where and how to present the held object so its human-grasp area faces the person.

    ``T_world_grasp``: the gripper pose at grasp time; ``object_points`` (N, 3) world at grasp time
    with ``human_area`` (N,) bool, or ``human_centre`` (3,) given directly.
    Fixed base: ``handover_position`` (3,) where the object's centre goes (default in front of the
    robot) and ``person_axis`` (3,) the base -> person direction (default +x).
    Legged: ``palm_position`` (3,) the detected palm; the object's centre goes ``standoff_m`` in
    front of it toward ``current_ee_pose`` unless ``handover_position`` is given.
    ``q_seed`` (7,) seeds the IK (e.g. the configuration at grasp time).
    ``servo_plan_id``: the robot bridge's plan, for which the planner (if it has a key) signs a
    :class:`ServoPermit` around the pose it plans, valid ``servo_valid_for_s`` (capped by the planner)
    from the turn to the person until the release.
    ``constraints``: the object-state constraints made for this grasp, which the pose must keep.
    """

    T_world_grasp: Transform
    object_points: Rows3
    human_area: Annotated[np.ndarray, Array("bool", (-1,))] | None = None
    human_centre: Vector3 | None = None
    platform: Literal["fixed", "legged"] = "fixed"
    handover_position: Vector3 | None = None
    person_axis: Vector3 | None = None
    palm_position: Vector3 | None = None
    current_ee_pose: Transform | None = None
    standoff_m: float = Field(default=0.12, ge=0.0, le=0.5)
    q_seed: JointVector | None = None
    servo_plan_id: str | None = Field(default=None, min_length=1, max_length=64)
    servo_valid_for_s: float = Field(default=60.0, gt=0.0, le=600.0)
    constraints: list[PoseConstraint] = Field(default_factory=list, max_length=8)


class PlanHandoverReply(WireModel):
    """The gripper pose at handover and what it does to the object.

    ``T_world_object_delta`` (4, 4): the rigid motion of the held object,
    ``p_handover = delta @ p_grasp``. ``facing_direction`` (3,) unit: object centre -> human-area
    centre at handover; ``person_direction`` (3,) unit: the direction it was asked to face.
    ``faces``: ``human_area``, or ``away_from_grasp`` where the area marks no point or is centred on
    the object (then the side away from the hand faces the person).
    ``reachable``: Panda IK found ``q_handover`` (fixed base); ``None`` on the legged platform.
    ``servo_permit``: the signed permit asked for with ``servo_plan_id`` (``None``: not asked, no
    key, or no room to follow around the pose: the bridge presents once).
    ``constraint_margin_deg``: how far inside the request's constraints the pose is (``None``: none).
    """

    T_world_grasp_at_handover: Transform
    T_world_object_delta: Transform
    object_centre: Vector3
    facing_direction: Vector3
    person_direction: Vector3
    facing_error_deg: float = Field(ge=0.0)
    reachable: bool | None
    faces: Literal["human_area", "away_from_grasp"] = "human_area"
    q_handover: JointVector | None = None
    servo_permit: ServoPermit | None = None
    constraint_margin_deg: float | None = None
    timings_ms: dict[str, float] = Field(default_factory=dict)


class Waypoint(WireModel):
    """One waypoint: a gripper pose ``T_world_grasp`` (solved by IK) or a joint configuration ``q``.

    ``label``: pregrasp, grasp, lift, handover ...; ``linear``: reach a pose waypoint along a straight
    line from the previous waypoint (approach, lift) rather than freely in joint space.
    """

    label: str = Field(default="", max_length=64)
    T_world_grasp: Transform | None = None
    q: JointVector | None = None
    linear: bool = True


class PlanTrajectoryRequest(WireModel):
    """Joint trajectory from ``q_start`` through ``waypoints``, time-parameterised by toppra under the
    Panda's velocity and acceleration limits times the given scales; sampled every ``sample_dt_s``;
    valid for ``valid_for_s`` after planning. ``gripper_width_m``: the opening to command at the end."""

    q_start: JointVector
    waypoints: list[Waypoint] = Field(min_length=1, max_length=64)
    gripper_width_m: float | None = None
    velocity_scale: float = Field(default=0.5, gt=0.0, le=1.0)
    acceleration_scale: float = Field(default=0.5, gt=0.0, le=1.0)
    sample_dt_s: float = Field(default=0.01, ge=0.001, le=0.1)
    valid_for_s: float = Field(default=30.0, gt=0.0, le=600.0)
    label: str = Field(default="", max_length=64)


class PlanTrajectoryReply(WireModel):
    """The trajectory plus where each waypoint falls on it: ``waypoint_t_s`` (W,) and
    ``waypoint_q`` (W, 7), in the order of ``waypoint_labels``."""

    trajectory: JointTrajectory
    waypoint_labels: list[str]
    waypoint_t_s: Annotated[np.ndarray, Array("float64", (-1,))]
    waypoint_q: Annotated[np.ndarray, Array("float64", (-1, 7))]
    timings_ms: dict[str, float] = Field(default_factory=dict)
