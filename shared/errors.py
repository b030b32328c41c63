"""Coded errors: the one registry of error codes and the one base of every exception that carries one.

A :class:`CodedError` has the four fields of the wire's error reply
(:class:`shared.messages.ErrorReply`): ``code`` (an :class:`ErrorCode`), ``message``, ``retryable``
and ``details``. A handler raises one and the bus answers with it as it is
(:func:`shared.bus.error_reply`); the caller gets it back as a :class:`shared.bus.RemoteError` with
the same fields. Every code any part of the system answers or reports is a member of
:class:`ErrorCode`; its value is the wire string.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, ClassVar


class ErrorCode(StrEnum):
    """Every error code of the system, by who raises it; the value is what travels on the wire."""

    # ---- canonical (gRPC-like) and the codec's ------------------------------------------------------
    INVALID_ARGUMENT = "INVALID_ARGUMENT"
    BAD_MESSAGE = "BAD_MESSAGE"
    UNSUPPORTED_VERSION = "UNSUPPORTED_VERSION"
    SCHEMA_MISMATCH = "SCHEMA_MISMATCH"
    PAYLOAD_TOO_LARGE = "PAYLOAD_TOO_LARGE"
    NOT_FOUND = "NOT_FOUND"
    FAILED_PRECONDITION = "FAILED_PRECONDITION"
    DEADLINE_EXCEEDED = "DEADLINE_EXCEEDED"
    UNAVAILABLE = "UNAVAILABLE"
    RESOURCE_EXHAUSTED = "RESOURCE_EXHAUSTED"
    UNIMPLEMENTED = "UNIMPLEMENTED"
    CANCELLED = "CANCELLED"
    PERMISSION_DENIED = "PERMISSION_DENIED"
    INTERNAL = "INTERNAL"

    # ---- perception/segment -------------------------------------------------------------------------
    #: No frame in the request and none received on the frame stream (retryable).
    NO_FRAME = "NO_FRAME"
    #: The latest stream frame is older than the service's ``max_frame_age_s`` (retryable).
    STALE_FRAME = "STALE_FRAME"
    #: Inconsistent frame: rgb/depth/mask sizes differ, bad intrinsics or camera pose.
    INVALID_FRAME = "INVALID_FRAME"
    #: Depth is all zero, NaN or negative (or too few valid pixels to work with).
    NO_VALID_DEPTH = "NO_VALID_DEPTH"
    #: No support plane (table) found in the depth.
    NO_SUPPORT_PLANE = "NO_SUPPORT_PLANE"
    #: Nothing stands above the support plane (or the given mask holds no valid depth).
    NO_OBJECT = "NO_OBJECT"
    #: The object's cloud has too few points for the later stages (perception, transfer, planner).
    CLOUD_TOO_SMALL = "CLOUD_TOO_SMALL"
    #: The ``mask`` segmenter was asked for but the frame carries no mask.
    MASK_MISSING = "MASK_MISSING"
    #: No segmenter of that name is registered.
    UNKNOWN_SEGMENTER = "UNKNOWN_SEGMENTER"
    #: The segmenter exists but cannot load here (package or weights absent).
    SEGMENTER_UNAVAILABLE = "SEGMENTER_UNAVAILABLE"
    #: No hand detector of that name (``AFT_PERCEPTION_HAND_DETECTOR``).
    UNKNOWN_HAND_DETECTOR = "UNKNOWN_HAND_DETECTOR"
    #: The hand detector cannot load here (its extra, ``hands``, is not installed).
    HAND_DETECTOR_UNAVAILABLE = "HAND_DETECTOR_UNAVAILABLE"

    # ---- llm-reasoner -------------------------------------------------------------------------------
    #: No LLM provider of that name is registered.
    UNKNOWN_LLM_PROVIDER = "UNKNOWN_LLM_PROVIDER"
    #: The LLM's answer stayed invalid after the repair round.
    LLM_BAD_ANSWER = "LLM_BAD_ANSWER"

    # ---- transfer -----------------------------------------------------------------------------------
    #: The request names a part the exemplar does not have.
    UNKNOWN_PART = "UNKNOWN_PART"
    #: Points are not an (N, 3) array.
    BAD_SHAPE = "BAD_SHAPE"
    #: Points hold NaN or inf.
    NOT_FINITE = "NOT_FINITE"
    #: The mesh has zero surface area.
    NO_AREA = "NO_AREA"
    #: The Laplacian's eigensolver failed or gave non-finite eigenpairs.
    EIGEN_FAILED = "EIGEN_FAILED"

    # ---- grasp-planner ------------------------------------------------------------------------------
    #: No grasp scorer of that name is registered or installed.
    UNKNOWN_GRASP_SCORER = "UNKNOWN_GRASP_SCORER"
    #: Per-point arrays (points, normals, heat, area) do not have the same length.
    LENGTH_MISMATCH = "LENGTH_MISMATCH"
    #: A 4x4 pose is not rigid (rotation not orthonormal, det != 1, last row != 0 0 0 1).
    INVALID_POSE = "INVALID_POSE"
    #: A vector that must have a direction (normal, axis) is zero.
    ZERO_VECTOR = "ZERO_VECTOR"
    #: A gripper opening outside [0, the hand's maximum].
    WIDTH_OUT_OF_RANGE = "WIDTH_OUT_OF_RANGE"
    #: A field the chosen platform needs is absent (legged: current_ee_pose or palm_position).
    MISSING_FIELD = "MISSING_FIELD"
    #: A trajectory waypoint has no IK solution within the joint limits.
    UNREACHABLE = "UNREACHABLE"
    #: A joint configuration lies outside the Panda's joint limits.
    JOINT_LIMITS = "JOINT_LIMITS"
    #: The time parameterisation (toppra) found no feasible trajectory.
    TRAJECTORY_FAILED = "TRAJECTORY_FAILED"
    #: No pose (handover) or planned leg (bridge) keeps the object-state constraints (upright, point away).
    OBJECT_STATE = "OBJECT_STATE"

    # ---- the pipeline (shared.pipeline, shared.preview) ---------------------------------------------
    #: The reasoner does not know how the object is held for the task (or is not confident).
    UNKNOWN_OBJECT_OR_TASK = "UNKNOWN_OBJECT_OR_TASK"
    #: No exemplar of the database fits the object and task.
    NO_EXEMPLAR = "NO_EXEMPLAR"
    #: An object the reasoner does not know looks like no exemplar.
    NO_SIMILAR_EXEMPLAR = "NO_SIMILAR_EXEMPLAR"
    #: The planner found no feasible grasp.
    NO_GRASP = "NO_GRASP"
    #: A handover pose was asked for a plan this plan source did not make.
    UNKNOWN_PLAN = "UNKNOWN_PLAN"
    #: A preview has neither the current joint state nor a pre-grasp configuration to start from.
    NO_START = "NO_START"

    # ---- robot-bridge -------------------------------------------------------------------------------
    #: No grasp leaves the person's part free (refused unless a compromise is allowed).
    NOT_TASK_COMPLIANT = "NOT_TASK_COMPLIANT"
    # why the safety gate refused a trajectory (services.robot_bridge.safety; also the event's status)
    #: The motion command did not come from the grasp planner (key or signature).
    NOT_THE_PLANNER = "NOT_THE_PLANNER"
    #: Joint names, array shapes, timing or duration are not a trajectory the gate can check.
    BAD_TRAJECTORY = "BAD_TRAJECTORY"
    TRAJECTORY_NOT_FINITE = "TRAJECTORY_NOT_FINITE"
    #: Past its ``valid_until_ns`` (or its signature expired).
    TRAJECTORY_EXPIRED = "TRAJECTORY_EXPIRED"
    JOINT_LIMIT = "JOINT_LIMIT"
    VELOCITY_LIMIT = "VELOCITY_LIMIT"
    ACCELERATION_LIMIT = "ACCELERATION_LIMIT"
    JERK_LIMIT = "JERK_LIMIT"
    #: Velocities or accelerations disagree with the positions they come with.
    TRAJECTORY_INCONSISTENT = "TRAJECTORY_INCONSISTENT"
    #: The first point is not where the arm is.
    TRAJECTORY_DISCONTINUOUS = "TRAJECTORY_DISCONTINUOUS"
    #: Offboard services are gone: no motion until they are back.
    OFFBOARD_OUTAGE = "OFFBOARD_OUTAGE"
    #: A segment the bridge made under a servo permit leaves the permit's workspace.
    OUT_OF_PERMITTED_WORKSPACE = "OUT_OF_PERMITTED_WORKSPACE"
    #: A servo permit the planner signed for another plan than the one presented.
    PERMIT_FOR_ANOTHER_PLAN = "PERMIT_FOR_ANOTHER_PLAN"

    # ---- signatures (the ``signature`` detail of a ``PERMISSION_DENIED``; shared/signing.py) ---------
    SIGNATURE_NO_TRUSTED_KEY = "SIGNATURE_NO_TRUSTED_KEY"
    SIGNATURE_MISSING = "SIGNATURE_MISSING"
    SIGNATURE_MALFORMED = "SIGNATURE_MALFORMED"
    SIGNATURE_UNKNOWN_KEY = "SIGNATURE_UNKNOWN_KEY"
    SIGNATURE_INVALID = "SIGNATURE_INVALID"
    SIGNATURE_NOT_YET_VALID = "SIGNATURE_NOT_YET_VALID"
    SIGNATURE_EXPIRED = "SIGNATURE_EXPIRED"
    SIGNATURE_VALID_TOO_LONG = "SIGNATURE_VALID_TOO_LONG"
    SIGNATURE_REPLAYED = "SIGNATURE_REPLAYED"
    SIGNATURE_REPLAY_CACHE_FULL = "SIGNATURE_REPLAY_CACHE_FULL"
    #: Valid, but made as the answer to a request where a command is required (a receiver's rule).
    SIGNATURE_NOT_A_COMMAND = "SIGNATURE_NOT_A_COMMAND"
    #: Valid, but made as the answer to another request than the one it is offered for (a replay).
    SIGNATURE_WRONG_REQUEST = "SIGNATURE_WRONG_REQUEST"

    # ---- ros2-bridge (the ``result`` topic's refusals) -------------------------------------------------
    #: The request on the ``request`` topic is not the JSON the bridge reads.
    BAD_REQUEST = "BAD_REQUEST"
    #: Too many requests wait already.
    BUSY = "BUSY"


#: Codes a caller may retry without changing the request.
RETRYABLE_CODES = frozenset({ErrorCode.DEADLINE_EXCEEDED, ErrorCode.UNAVAILABLE, ErrorCode.RESOURCE_EXHAUSTED,
                             ErrorCode.NO_FRAME, ErrorCode.STALE_FRAME})


class CodedError(Exception):
    """An error with a ``code`` (a member of :class:`ErrorCode`), a one-line ``message``, whether the
    caller may ``retry`` unchanged (by default: the code is one of :data:`RETRYABLE_CODES`) and
    ``details`` for the report. ``str()`` is ``"CODE: message"``."""

    default_code: ClassVar[str] = ErrorCode.INTERNAL

    def __init__(self, code: str, message: str, details: dict[str, Any] | None = None, *,
                 retryable: bool | None = None) -> None:
        super().__init__(code, message)
        self.code = code
        self.message = message
        self.retryable = (code in RETRYABLE_CODES) if retryable is None else retryable
        self.details = details if details is not None else {}

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


class DefaultCodedError(CodedError):
    """A :class:`CodedError` raised with its message alone: the code is the class's ``default_code``
    unless one is given; ``str()`` is the message (a sentence for the user, who needs no code)."""

    def __init__(self, message: str, *, code: str | None = None, retryable: bool | None = None,
                 details: dict[str, Any] | None = None) -> None:
        super().__init__(code or self.default_code, message, details, retryable=retryable)

    def __str__(self) -> str:
        return self.message
