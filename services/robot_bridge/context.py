"""What the handover tree's nodes share: the planning seam (:class:`PlanSource`), the tree's
settings, the accepted command, the run's context, and the node base :class:`Step`. Apart from
:mod:`.tree` so that node modules (:mod:`.present`, :mod:`.keep_state`) and the tree that wires
them import it, not each other."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import py_trees
from py_trees.common import Status

from services.robot_bridge.drivers.base import Drivers
from services.robot_bridge.events import EventLog
from services.robot_bridge.hand import HandTracker
from services.robot_bridge.motion import MotionController
from shared.messages import ErrorCode
from shared.wire.bridge import HandoverMotion, HandoverPlan, PlannedMotion, PlanRequest
from shared.wire.common import Frame

# --------------------------------------------------------------------------------------------------
# the planning seam
# --------------------------------------------------------------------------------------------------


class PlanFailed(Exception):
    """A plan source could not plan; ``code`` as in :class:`shared.messages.ErrorCode` or a domain code."""

    def __init__(self, code: str, message: str, *, retryable: bool = True) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.retryable = retryable


class PlanSource(Protocol):
    """Where the bridge gets its motion from (the pipeline over the bus, or a script in tests).
    Requests and answers are the wire models of ``shared.wire.bridge``, so an implementation in
    ``shared/`` needs nothing from this package.

    Every method may raise :class:`PlanFailed` or a ``shared.bus.BusError`` (anything with ``code``,
    ``message`` and ``retryable``); the tree retries unless ``retryable`` is false.
    """

    async def plan(self, request: PlanRequest) -> HandoverPlan:
        """Grasp, handover pose and the chained trajectories approach, grasp, lift, to_person."""
        ...

    async def plan_handover(self, plan: HandoverPlan, q_start: np.ndarray, hand_world: np.ndarray) -> HandoverMotion:
        """The presentation aligned with the detected hand ``hand_world`` (3,) m, from ``q_start``
        (7,) rad (the end of ``to_person``), and the retreat from there."""
        ...

    async def plan_motion(self, q_start: np.ndarray, q_goal: np.ndarray, label: str) -> PlannedMotion:
        """A trajectory from ``q_start`` to ``q_goal`` (7,) rad: the rest of an interrupted motion."""
        ...


# --------------------------------------------------------------------------------------------------
# context
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TreeConfig:
    """Retries and timeouts of the tree (seconds, counts)."""

    tick_period_s: float = 0.02
    plan_timeout_s: float = 60.0
    plan_attempts: int = 3
    plan_backoff_s: float = 0.5
    grasp_attempts: int = 2
    gripper_timeout_s: float = 5.0
    pregrasp_margin_m: float = 0.02
    hand_timeout_s: float = 10.0
    hand_attempts: int = 2
    release_timeout_s: float = 30.0
    outage_timeout_s: float = 60.0
    resume_attempts: int = 3
    handover_timeout_s: float = 300.0


@dataclass
class HandoverCommand:
    """One accepted handover command."""

    handover_id: str
    object_name: str
    task: str
    scene: str | None = None
    frame: Frame | None = None
    person_position_world: np.ndarray | None = None
    #: Hand over a plan that is not task compliant (the robot holds the person's part), saying so.
    allow_compromise: bool = False


#: The plan's grasp closes on the person's part and the command did not allow a compromise.
NOT_TASK_COMPLIANT = "NOT_TASK_COMPLIANT"


@dataclass
class HandoverContext:
    """Everything the nodes share: the command, the robot, and what the run has learnt so far."""

    command: HandoverCommand
    drivers: Drivers
    motion: MotionController
    events: EventLog
    source: PlanSource
    config: TreeConfig = field(default_factory=TreeConfig)
    frame: Frame | None = None
    plan: HandoverPlan | None = None
    presentation: HandoverMotion | None = None
    hand_world: np.ndarray | None = None
    #: The hand stream's latest hand (the service feeds it), for following the hand while presenting.
    hands: HandTracker | None = None
    plan_requests: int = 0
    #: Set by a node whose failure no retry can fix (the plan source said so).
    fatal: str = ""
    outcome: str = "running"
    reason: str = ""

    @property
    def commander(self) -> str:
        return f"tree:{self.command.handover_id}"


#: Anything that says where a trajectory came from (``key``) and who made it (``source``).
Provenance = HandoverPlan | HandoverMotion | PlannedMotion


def describe_error(exc: BaseException) -> str:
    """``CODE: message`` of a plan-source, bus or timeout failure."""
    if isinstance(exc, TimeoutError):
        return f"{ErrorCode.DEADLINE_EXCEEDED}: timed out"
    code = getattr(exc, "code", None)
    message = getattr(exc, "message", None) or str(exc)
    return f"{code}: {message}" if code else f"{type(exc).__name__}: {message}"


# --------------------------------------------------------------------------------------------------
# the node base
# --------------------------------------------------------------------------------------------------


class Step(py_trees.behaviour.Behaviour):
    """A node with the run's context; :meth:`fail` fails saying why."""

    def __init__(self, name: str, ctx: HandoverContext) -> None:
        super().__init__(name)
        self.ctx = ctx

    def fail(self, message: str) -> Status:
        self.feedback_message = message
        return Status.FAILURE
