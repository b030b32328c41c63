"""Messages of the robot bridge: handover command and status, motion commands, events, and the plan
the bridge executes (what a plan source hands it)."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel
from shared.signing import Signature
from shared.wire.common import Frame, JointTrajectory, Transform, Vector3

#: A point in the world (robot base) frame, (3,) float64 metres.
Point = Annotated[np.ndarray, Array("float64", (3,))]


class HandPoint(WireModel):
    """The person's hand, as a detector or a ROS 2 topic sees it: the palm centre ``position_m`` (3,)
    in ``frame_id`` (the bridge takes its base frame, ``panda_link0``), the palm's outward normal
    ``palm_normal`` (3,, any length) when known, the time of the observation ``stamp_ns`` (unix ns).

    Anyone may publish it: a hand point only steers a presentation the planner permitted, inside
    the permit's workspace and through the gate (see :class:`ServoPermit`)."""

    frame_id: str = Field(min_length=1, max_length=64)
    position_m: Vector3
    palm_normal: Vector3 | None = None
    stamp_ns: int = Field(ge=0, lt=2**63)
    confidence: float = Field(default=1.0, ge=0.0, le=1.0)
    source: str = Field(default="", max_length=64)


class ServoPermit(WireModel):
    """The planner's permission for the bridge to steer the presentation of ``plan_id`` itself (the
    re-targeting's short segments are made on the robot, so no planner signs them): the TCP stays
    within ``radius_m`` of ``centre_world`` and above ``z_min_m``, every segment passes the gate, and
    the permit counts until ``valid_until_ns`` (unix ns) with the planner's ``signature``."""

    plan_id: str = Field(min_length=1, max_length=64)
    centre_world: Point
    radius_m: float = Field(gt=0.0, le=0.6)
    z_min_m: float = Field(ge=-0.5, le=2.0)
    valid_until_ns: int = Field(ge=0, lt=2**63)
    signature: Signature | None = None


class HeldObject(WireModel):
    """The object as it sits in the gripper (rigid): its centre ``centre_grip`` (3,) and the centre of
    the person's part ``human_area_grip`` (3,, ``None``: none marked) in the gripper (TCP) frame, m."""

    centre_grip: Vector3
    human_area_grip: Vector3 | None = None


class PoseConstraint(WireModel):
    """An object-state constraint (:class:`shared.wire.reasoner.ObjectConstraint`) made concrete for
    one grasp: ``axis_grip`` (3,) is, in the gripper frame, the object's up (``upright``) or the
    direction from its centre to the dangerous ``part`` (``point_away``)."""

    kind: Literal["upright", "point_away"]
    bound_deg: float = Field(gt=0.0, lt=180.0)
    axis_grip: Vector3
    part: str = Field(default="", max_length=64)


class HandoverRequest(WireModel):
    """Command one handover: fetch ``object_name`` and present it for ``task``.

    The frame comes from ``frame`` if given, else from the bridge's camera (``scene`` names a scene
    file for the sim camera). ``person_position_world`` is where the person stands (the handover
    spot is computed from it); ``None`` uses the bridge's default handover area.
    ``allow_compromise``: hand over even when no grasp leaves the person's part free (the plan is
    not task compliant); the bridge then tells the person which part the robot holds. Otherwise
    such a handover aborts with ``NOT_TASK_COMPLIANT`` before the arm moves.
    """

    object_name: str = Field(min_length=1, max_length=200)
    task: str = Field(min_length=1, max_length=2000)
    scene: str | None = None
    frame: Frame | None = None
    person_position_world: Point | None = None
    allow_compromise: bool = False


class HandoverReply(WireModel):
    """The command was accepted; follow it with ``status`` or the ``events`` stream."""

    accepted: bool
    handover_id: str


class BridgeStatusRequest(WireModel):
    """Ask for the bridge's state (and the outcome of ``handover_id`` if given)."""

    handover_id: str | None = None


class BridgeStatusReply(WireModel):
    """What the bridge is doing now.

    ``state`` is the handover's: ``idle`` (none yet), ``running``, ``succeeded``, ``aborted``.
    ``phase`` is the deepest running node of the tree. ``q`` (7,) rad. ``motion`` is the arm's:
    ``idle``, ``moving``, ``finished`` or ``stopped`` (stopped before the end, ``stop_reason``).
    ``outage`` lists the watched services that are gone (motion is disabled meanwhile).
    ``signature``: the bridge's, made as the answer to the status request (:mod:`shared.signing`), so
    that what a client reads about the arm and the outcome is the bridge's word.
    """

    state: Literal["idle", "running", "succeeded", "aborted"]
    handover_id: str = ""
    phase: str = ""
    reason: str = ""
    driver: str
    q: Annotated[np.ndarray, Array("float64", (-1,))]
    gripper_width_m: float = Field(ge=0)
    holding: bool
    motion: Literal["idle", "moving", "finished", "stopped"]
    stop_reason: str = ""
    outage: list[str] = []
    events: int = Field(ge=0, default=0)
    signature: Signature | None = None


class ExecuteRequest(WireModel):
    """A trajectory to execute now: it runs only if the grasp planner's key signed it as a command
    (see the bridge's safety), whoever sends it."""

    trajectory: JointTrajectory


class ExecuteReply(WireModel):
    """The trajectory passed the gate and is executing."""

    accepted: bool
    plan_id: str
    duration_s: float = Field(ge=0)


class MotionHeartbeat(WireModel):
    """Sent by the commander of an executing trajectory; motion stops when heartbeats go stale.
    Counts only with the planner's ``signature`` (:mod:`shared.signing`), each one used once."""

    plan_id: str
    signature: Signature | None = None


class BridgeEvent(WireModel):
    """One transition of the bridge, in order (``seq`` counts per bridge process).

    ``kind``: ``node`` (a tree node changed ``status``), ``handover`` (accepted / finished),
    ``motion`` (started / finished / stopped), ``safety`` (refused by the gate or the authority,
    watchdog stop), ``outage`` (a watched service left or returned). ``signature``: the bridge's
    (:mod:`shared.signing`), so that a client can tell its events from forged ones.
    """

    seq: int = Field(ge=0)
    t_ns: int
    kind: Literal["node", "handover", "motion", "safety", "outage"]
    handover_id: str = ""
    node: str = ""
    status: str = ""
    message: str = ""
    details: dict[str, str] = {}
    signature: Signature | None = None


class PlanRequest(WireModel):
    """What the bridge asks its plan source: plan a handover of ``object_name`` for ``task`` seen in
    ``frame``, starting from ``q_start`` (7,) rad; ``person_position_world`` or ``None``;
    ``allow_compromise``: plan the motion even when no grasp leaves the person's part free (else the
    source may refuse before planning it)."""

    handover_id: str
    frame: Frame
    object_name: str
    task: str
    q_start: Annotated[np.ndarray, Array("float64", (-1,))]
    person_position_world: Point | None = None
    allow_compromise: bool = False


class HandoverPlan(WireModel):
    """What the bridge needs from the pipeline to pick the object.

    ``T_world_grasp`` (4, 4) gripper pose at the grasp, ``width_m`` the object's width between the
    fingers, ``T_world_handover`` (4, 4) the gripper pose that presents the object to the person.
    Trajectories, chained (each starts where the previous ends): ``approach`` from the current
    state to the pre-grasp, ``grasp`` to the grasp, ``lift``, ``to_person`` (turn to the person and
    approach the handover pose). ``source`` (``service/instance``) and ``key`` say who made them
    and where they came from: only the grasp planner may command motion.
    ``task_compliant``: the grasp leaves the person's part free; when false, ``robot_holds`` names
    the part(s) of the person's the hand closes on (the planner's best compromise).
    """

    plan_id: str
    T_world_grasp: Transform
    width_m: float = Field(ge=0, le=0.2)
    T_world_handover: Transform
    approach: JointTrajectory
    grasp: JointTrajectory
    lift: JointTrajectory
    to_person: JointTrajectory
    source: str
    key: str
    details: dict[str, str] = {}
    task_compliant: bool = True
    robot_holds: str = Field(default="", max_length=200)
    #: Where the object and the person's part sit in the gripper (for re-targeting), if known.
    held: HeldObject | None = None
    #: What the object's state must keep from lift to release (the reasoner's, made concrete).
    constraints: list[PoseConstraint] = Field(default_factory=list, max_length=8)
    #: The planner's permit to follow the hand while presenting (``None``: present once, as planned).
    servo_permit: ServoPermit | None = None


class HandoverMotion(WireModel):
    """The last stretch, planned once the hand is seen: ``present`` from the current state to the
    pose aligned with the hand, ``retreat`` back from there once released; provenance as in
    :class:`HandoverPlan`."""

    present: JointTrajectory
    retreat: JointTrajectory
    T_world_handover: Transform
    source: str
    key: str


class PlannedMotion(WireModel):
    """One trajectory from a plan source (e.g. the rest of an interrupted one), with its provenance."""

    trajectory: JointTrajectory
    source: str
    key: str
