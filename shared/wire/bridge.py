"""Messages of the robot bridge: handover command and status, motion commands, events, and the plan
the bridge executes (what a plan source hands it)."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from shared.messages import Array, WireModel
from shared.signing import Signature
from shared.wire.common import Frame, JointTrajectory, Transform

#: A point in the world (robot base) frame, (3,) float64 metres.
Point = Annotated[np.ndarray, Array("float64", (3,))]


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
    ``frame``, starting from ``q_start`` (7,) rad; ``person_position_world`` or ``None``."""

    handover_id: str
    frame: Frame
    object_name: str
    task: str
    q_start: Annotated[np.ndarray, Array("float64", (-1,))]
    person_position_world: Point | None = None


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
