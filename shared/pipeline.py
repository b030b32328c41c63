"""The typed client of the whole pipeline: frame + "object, task" -> grasp and handover pose.

Stages, over the bus (paper Fig. 2): perception ``segment`` and reasoner ``task`` run together;
then reasoner ``localise`` and ``match`` together; then transfer; then the grasp planner's
``plan_grasp`` and ``plan_handover``. Every stage's failure surfaces as a :class:`PipelineError`
naming the stage, with the remote error's code. Used by the CLI (``plan``, ``demo``) and by the
robot bridge's plan source (:mod:`services.robot_bridge.plan_source`); imports only wire models, so
it stays light on the robot.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from pydantic import ValidationError

from shared.bus import BusError, Caller
from shared.channels import (
    LOCALISE,
    MATCH,
    PLAN_GRASP,
    PLAN_HANDOVER,
    PLAN_TRAJECTORY,
    RETRIEVE,
    SEGMENT,
    TASK,
    TRANSFER,
    Rep,
    Req,
    RpcChannel,
)
from shared.errors import CodedError, ErrorCode
from shared.geometry import BASE_FRAME, TOOL_FRAME, named_pose
from shared.object_state import pose_constraints
from shared.signing import SignatureError, check_answers
from shared.wire.bridge import PoseConstraint
from shared.wire.common import Frame, PartPair
from shared.wire.perception import SegmentReply, SegmentRequest
from shared.wire.planner import (
    PlanGraspReply,
    PlanGraspRequest,
    PlanHandoverReply,
    PlanHandoverRequest,
    PlanTrajectoryReply,
    PlanTrajectoryRequest,
    TablePlane,
    Waypoint,
)
from shared.wire.reasoner import (
    ExemplarSummary,
    LocaliseReply,
    LocaliseRequest,
    MatchReply,
    MatchRequest,
    TaskReply,
    TaskRequest,
)
from shared.wire.transfer import RetrievedExemplar, RetrieveReply, RetrieveRequest, TransferReply, TransferRequest

A = TypeVar("A")
B = TypeVar("B")

#: Below this confidence the pipeline does not trust the reasoner's answer.
MIN_CONFIDENCE = 0.2
#: Below this shape similarity (:mod:`services.transfer.retrieval`) an object the reasoner does not
#: know is refused rather than planned with an exemplar it does not resemble. Set from procedural
#: held-out views with their own class left out of the library (``eval retrieval --no-real``): their
#: best similarity has its 2nd percentile at 0.09, so a shape below 0.05 is farther from every
#: exemplar than nearly any tool of another class.
MIN_SHAPE_SIMILARITY = 0.05
#: How many of the most similar exemplars the reasoner may choose from for an object it does not know.
BY_SHAPE_CANDIDATES = 8
#: How many of them are tried, in the reasoner's order, while the planner finds no grasp that leaves
#: the transferred human area free.
BY_SHAPE_TRIES = 3
#: Where the planner's human area comes from: the transferred affordance alone, or with the coarse
#: regions the reasoner labelled with a held part added (see :func:`planner_human_area`).
AREA_SOURCES = ("transfer", "transfer+regions")


class PipelineError(CodedError):
    """A stage failed: ``stage`` names it, ``code`` is the remote (or pipeline) error code."""

    def __init__(self, stage: str, code: str, message: str, *, retryable: bool = False,
                 details: dict[str, Any] | None = None) -> None:
        super().__init__(code, message, details, retryable=retryable)
        self.stage = stage

    def __str__(self) -> str:
        return f"{self.stage}: {self.code}: {self.message}"


@dataclass
class HandoverSpot:
    """Where the person is. Fixed base: ``position`` (3,) of the handover and the base -> person
    ``axis``; legged: the detected ``palm`` position (3,) and the current end-effector pose
    ``ee_pose`` (4, 4), which is also the legged platform's grasp feasibility reference."""

    position: np.ndarray | None = None
    axis: np.ndarray | None = None
    palm: np.ndarray | None = None
    ee_pose: np.ndarray | None = None
    platform: str = "fixed"


@dataclass
class PlanResult:
    """Everything the pipeline learnt, stage by stage."""

    object_name: str
    task_text: str
    segment: SegmentReply
    task: TaskReply
    localise: LocaliseReply
    match: MatchReply
    transfer: TransferReply
    grasp: PlanGraspReply
    handover: PlanHandoverReply
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: What the planner avoided: (N,) heat in [0, 1] and (N,) bool area on the segment's points.
    human_heat: np.ndarray | None = None
    human_area: np.ndarray | None = None
    #: How the exemplar was chosen: ``how`` (``by_name``: the reasoner's match; ``by_shape``:
    #: retrieval for an object the reasoner does not know), ``similarity``, ``confidence``, ``reason``.
    exemplar_choice: dict[str, Any] = field(default_factory=dict)
    #: The reasoner's object-state constraints made concrete for the chosen grasp (the handover pose
    #: keeps them), and those that could not be (``kind part: why``).
    constraints: list[PoseConstraint] = field(default_factory=list)
    constraints_missing: list[str] = field(default_factory=list)

    @property
    def T_world_grasp(self) -> np.ndarray:
        """The chosen grasp, (4, 4) float64."""
        return np.asarray(self.grasp.T_world_grasp[0])

    @property
    def task_compliant(self) -> bool:
        """The chosen grasp leaves the person's part free (the planner's ``task_compliant``)."""
        return bool(self.grasp.task_compliant)

    @property
    def robot_holds(self) -> str:
        """The person's part(s) the hand closes on when the grasp is not task compliant, else ``""``."""
        return "" if self.task_compliant else (", ".join(self.task.human_parts) or "the part you hold")

    def summary(self, frame: Frame | None = None) -> dict[str, Any]:
        """The ``result.json`` object: exemplar, part mapping, human parts, grasp, handover, timings;
        with ``frame``, also the camera's pose (its optical frame ``frame.camera`` in the base frame)."""
        g = self.grasp
        return {
            "object": self.object_name,
            "task": self.task_text,
            "exemplar": self.match.exemplar_id,
            "exemplar_choice": dict(self.exemplar_choice),
            "part_mapping": [{"query_part": p.query_part, "exemplar_part": p.exemplar_part}
                             for p in self.match.part_mapping],
            "human_parts": list(self.task.human_parts),
            "grasp": {
                "pose": named_pose(self.T_world_grasp, BASE_FRAME, TOOL_FRAME),
                "T_world_grasp": np.round(self.T_world_grasp, 6).tolist(),
                "width_m": round(float(g.width_m[0]), 5),
                "terms": {"s_heat": float(g.s_heat[0]), "d_human": float(g.d_human[0]),
                          "q": float(g.q[0]), "J": float(g.J[0])},
                "n_candidates": len(g.width_m),
                "task_compliant": self.task_compliant,
                "human_overlap": 0 if g.human_overlap is None else int(g.human_overlap[0]),
                "robot_holds": self.robot_holds,
            },
            "handover": {
                "pose": named_pose(np.asarray(self.handover.T_world_grasp_at_handover), BASE_FRAME, TOOL_FRAME),
                "T_world_grasp": np.round(np.asarray(self.handover.T_world_grasp_at_handover), 6).tolist(),
                "reachable": self.handover.reachable,
                "facing_error_deg": round(float(self.handover.facing_error_deg), 2),
                "constraints": [{"kind": c.kind, "part": c.part, "bound_deg": c.bound_deg} for c in self.constraints],
                "constraints_not_kept": list(self.constraints_missing),
                "constraint_margin_deg": (None if self.handover.constraint_margin_deg is None
                                          else round(float(self.handover.constraint_margin_deg), 2)),
            },
            "part_centres_frame_id": BASE_FRAME,
            "part_centres": {k: np.round(np.asarray(v), 4).tolist() for k, v in self.localise.part_centres.items()},
            "timings_ms": {k: round(v, 1) for k, v in self.timings_ms.items()},
            "provider": self.task.provider + (" (fallback)" if self.task.fallback_used else ""),
            "camera": None if frame is None else named_pose(np.asarray(frame.T_world_camera), BASE_FRAME, frame.camera),
        }


#: ``progress(stage, event, elapsed_ms)``: ``event`` is ``"start"`` (``elapsed_ms`` None), ``"done"`` or
#: ``"failed"``; called on the event loop as each stage starts and ends (the CLI prints it).
StageProgress = Callable[[str, str, float | None], None]


class Pipeline:
    """Runs the stages over ``bus``; ``timeouts_s`` overrides a channel's default per method;
    ``area_source`` (one of :data:`AREA_SOURCES`) says what the planner keeps the hand off;
    ``progress`` (a :data:`StageProgress`) hears each stage start and end. The three reasoner stages
    (task, then localise and match) share one budget of ``reasoner_budget_s`` (default: the ``task``
    channel's timeout), so a stalled provider costs it once, not three times."""

    def __init__(self, bus: Caller, *, timeouts_s: dict[str, float] | None = None, n_regions: int = 5,
                 max_points: int = 3000, area_source: str = "transfer+regions",
                 reasoner_budget_s: float | None = None, progress: StageProgress | None = None) -> None:
        if area_source not in AREA_SOURCES:
            raise ValueError(f"area_source must be one of {AREA_SOURCES}, not {area_source!r}")
        self.bus = bus
        self.timeouts_s = timeouts_s or {}
        self.reasoner_budget_s = TASK.timeout_s if reasoner_budget_s is None else reasoner_budget_s
        self.n_regions = n_regions
        self.max_points = max_points
        self.area_source = area_source
        self.progress = progress

    async def _call(self, stage: str, channel: RpcChannel[Req, Rep], request: Req,
                    timings: dict[str, float], deadline: float | None = None, *, signed_answer: str = "") -> Rep:
        """One stage's RPC; ``deadline`` (``time.monotonic()``) shortens its timeout to a shared budget;
        ``signed_answer`` names a signed field of the reply that must answer this request (if signed)."""
        t0 = time.perf_counter()
        timeout_s = self.timeouts_s.get(channel.method, channel.timeout_s)
        outcome = "failed"
        if self.progress:
            self.progress(stage, "start", None)
        try:
            if deadline is not None:
                if deadline - time.monotonic() <= 0:
                    raise PipelineError(stage, ErrorCode.DEADLINE_EXCEEDED, f"the reasoner's budget of "
                                        f"{self.reasoner_budget_s:g} s was spent before this stage", retryable=True)
                timeout_s = min(timeout_s, deadline - time.monotonic())
            if not signed_answer:
                reply = await self.bus.call(channel, request, timeout_s=timeout_s)
            else:  # a planner-signed answer to somebody else's request, replayed as the answer to this one?
                reply, meta = await self.bus.call_with_meta(channel, request, timeout_s=timeout_s)
                signature = getattr(getattr(reply, signed_answer), "signature", None)
                try:
                    if signature is not None:
                        check_answers(signature, meta.id)  # the bus checked that meta.id is this request's
                except SignatureError as exc:
                    raise PipelineError(stage, ErrorCode.PERMISSION_DENIED, exc.message) from None
            outcome = "done"
            return reply
        except BusError as exc:
            raise PipelineError(stage, exc.code, exc.message, retryable=exc.retryable, details=exc.details) from exc
        finally:
            timings[stage] = (time.perf_counter() - t0) * 1000
            if self.progress:
                self.progress(stage, outcome, timings[stage])

    async def plan(self, frame: Frame | None, object_name: str, task_text: str,
                   spot: HandoverSpot | None = None, *, allow_compromise: bool = True,
                   servo_plan_id: str | None = None, servo_valid_for_s: float = 60.0) -> PlanResult:
        """Frame (``None`` = the latest streamed one) -> the chosen grasp and the handover pose (with
        the planner's servo permit for the bridge's plan ``servo_plan_id``, if given). Without
        ``allow_compromise``, a grasp that is not task compliant is refused (``NOT_TASK_COMPLIANT``)
        before the handover pose is sought (facing the person's part to them with the hand on it is
        rarely reachable, and the search for it tries every roll)."""
        spot = spot or HandoverSpot()
        timings: dict[str, float] = {}
        t_start = time.perf_counter()
        reasoner_deadline = time.monotonic() + self.reasoner_budget_s
        try:  # the caller's arguments (an empty or 100 KB task ...) are refused before any stage starts
            segment_request = SegmentRequest(frame=frame, object_name=object_name, task_text=task_text,
                                             n_regions=self.n_regions, max_points=self.max_points)
            task_request = TaskRequest(object_name=object_name, task_text=task_text)
        except ValidationError as exc:
            first = exc.errors()[0]
            raise PipelineError("request", ErrorCode.INVALID_ARGUMENT,
                                f"{'.'.join(map(str, first['loc']))}: {first['msg']}") from None
        segment, task = await _both(
            self._call("perception", SEGMENT, segment_request, timings),
            self._call("task_reasoning", TASK, task_request, timings, reasoner_deadline))
        if task.object_class is None:  # an object the reasoner does not know: an exemplar by shape
            localise, match, transfer, choice, (heat, area), grasp = await self._by_shape(
                segment, object_name, task_text, spot, timings, reasoner_deadline)
        else:
            if not task.human_parts or task.confidence < MIN_CONFIDENCE:
                raise PipelineError("task_reasoning", ErrorCode.UNKNOWN_OBJECT_OR_TASK,
                                    f"the reasoner does not know how a person holds a {object_name} to "
                                    f"{task_text} (confidence {task.confidence:.2f}): {task.rationale}")
            parts = list(dict.fromkeys([*task.human_parts, *task.free_parts]))
            localise, match = await _both(
                self._call("part_localisation", LOCALISE,
                           LocaliseRequest(object_name=object_name, task_text=task_text, regions=segment.regions,
                                           object_length_m=max(segment.length_m, 1e-3), known_part_names=parts),
                           timings, reasoner_deadline),
                self._call("part_matching", MATCH,
                           MatchRequest(object_name=object_name, task_text=task_text, query_parts=parts), timings,
                           reasoner_deadline))
            if match.exemplar_id is None:
                raise PipelineError("part_matching", ErrorCode.NO_EXEMPLAR,
                                    f"no exemplar of the database fits {object_name} / {task_text}: {match.rationale}")
            transfer = await self._call("transfer", TRANSFER, TransferRequest(
                points=segment.points_world, normals=segment.normals_world,
                camera_position=segment.camera_position_world, exemplar_id=match.exemplar_id,
                part_mapping=match.part_mapping, query_part_centres=dict(localise.part_centres),
                alignment_parts=match.alignment_parts, up=table_normal(segment)), timings)
            held = (held_region_mask(segment, localise, task.human_parts) if self.area_source == "transfer+regions"
                    else np.zeros(len(segment.points_world), dtype=bool))
            choice = {"how": "by_name", "similarity": None, "confidence": match.confidence,
                      "reason": match.rationale}
            heat, area = planner_human_area(transfer.human_heat, transfer.human_area, held)
            grasp = await self._call("grasp_planning", PLAN_GRASP,
                                     grasp_request(segment, heat, area, spot), timings)
        if len(grasp.width_m) == 0:
            raise PipelineError("grasp_planning", ErrorCode.NO_GRASP, f"no feasible grasp on the {object_name} "
                                f"(rejected: {grasp.counts.n_rejected}, unreachable: {grasp.counts.n_unreachable})")
        if not grasp.task_compliant and not allow_compromise:
            raise PipelineError("grasp_planning", ErrorCode.NOT_TASK_COMPLIANT,
                                "no grasp leaves the person's part free "
                                f"(the robot would hold the {', '.join(task.human_parts) or 'part the person holds'}); "
                                "allow a compromise to hand it over anyway")
        constraints, missing = pose_constraints(task.constraints, grasp.T_world_grasp[0],
                                                np.asarray(segment.points_world).mean(axis=0),
                                                localise.part_centres, table_normal(segment))
        handover = await self._call("handover_pose", PLAN_HANDOVER, PlanHandoverRequest(
            T_world_grasp=grasp.T_world_grasp[0], object_points=segment.points_world,
            human_area=area, platform=spot.platform, handover_position=spot.position,
            person_axis=spot.axis, palm_position=spot.palm, current_ee_pose=spot.ee_pose,
            q_seed=None if grasp.q_grasp is None else grasp.q_grasp[0], servo_plan_id=servo_plan_id,
            servo_valid_for_s=servo_valid_for_s, constraints=constraints), timings,
            signed_answer="servo_permit" if servo_plan_id else "")
        timings["total"] = (time.perf_counter() - t_start) * 1000
        return PlanResult(object_name, task_text, segment, task, localise, match, transfer, grasp, handover, timings,
                          heat, area, choice, constraints, missing)

    async def _by_shape(self, segment: SegmentReply, object_name: str, task_text: str, spot: HandoverSpot,
                        timings: dict[str, float], reasoner_deadline: float
                        ) -> tuple[LocaliseReply, MatchReply, TransferReply, dict[str, Any],
                                   tuple[np.ndarray, np.ndarray], PlanGraspReply]:
        """For an object the reasoner does not know: the library exemplars that resemble it in shape
        (at least :data:`MIN_SHAPE_SIMILARITY`, the :data:`BY_SHAPE_CANDIDATES` most similar) go to
        the reasoner's ``match`` with their similarities; it reads the task for the object itself and
        picks the exemplar whose parts can do what the task needs, saying which of them the person
        holds for it. Aligned on the part centres the exemplar's nearest view places on the query
        (else without part centres); those held parts, whole, are the transferred human area (no held
        regions of our own), and the grasp is planned on it. Where the planner finds no grasp that
        leaves that area free, the human area leaves the robot nothing to hold, which no handover
        has: the reasoner's next choice is tried, :data:`BY_SHAPE_TRIES` exemplars at most. A shape
        that resembles no exemplar is refused (``NO_SIMILAR_EXEMPLAR``)."""
        retrieved: RetrieveReply = await self._call(
            "retrieval", RETRIEVE, RetrieveRequest(points=segment.points_world, top_k=BY_SHAPE_CANDIDATES), timings)
        best = retrieved.ranked[0] if retrieved.ranked else None
        if best is None or best.similarity < MIN_SHAPE_SIMILARITY:
            found = f"best {best.exemplar_id} ({best.object_class}) at {best.similarity:.2f}" if best else "none"
            raise PipelineError("retrieval", ErrorCode.NO_SIMILAR_EXEMPLAR,
                                f"the reasoner does not know {object_name!r} and no exemplar looks like it "
                                f"({found}; at least {MIN_SHAPE_SIMILARITY} needed)")
        candidates = [r for r in retrieved.ranked if r.similarity >= MIN_SHAPE_SIMILARITY]
        no_regions = np.zeros(len(segment.points_world), dtype=bool)
        refused: list[str] = []
        while True:
            match, transfer, choice = await self._exemplar_by_shape(
                segment, object_name, task_text, retrieved, [r for r in candidates if r.exemplar_id not in refused],
                timings, reasoner_deadline)
            heat_area = planner_human_area(transfer.human_heat, transfer.human_area, no_regions)
            grasp = await self._call("grasp_planning", PLAN_GRASP, grasp_request(segment, *heat_area, spot), timings)
            if (grasp.task_compliant or len(grasp.width_m) == 0 or len(refused) + 1 >= BY_SHAPE_TRIES
                    or len(candidates) - len(refused) <= 1):
                break
            refused.append(str(match.exemplar_id))
        choice["no_free_grasp_with"] = refused
        return LocaliseReply(labels=[], provider="none"), match, transfer, choice, heat_area, grasp

    async def _exemplar_by_shape(self, segment: SegmentReply, object_name: str, task_text: str,
                                 retrieved: RetrieveReply, candidates: list[RetrievedExemplar],
                                 timings: dict[str, float], reasoner_deadline: float
                                 ) -> tuple[MatchReply, TransferReply, dict[str, Any]]:
        """The reasoner's choice among ``candidates`` (best by shape first) and its transfer; a
        reasoner that picks none leaves the most similar, held where its annotation says."""
        best = candidates[0]
        match: MatchReply = await self._call("part_matching", MATCH, MatchRequest(
            object_name=object_name, task_text=task_text, exemplars=[
                ExemplarSummary(id=r.exemplar_id, object_class=r.object_class, task=r.task,
                                part_names=r.part_names, human_parts=r.human_parts, shape_similarity=r.similarity)
                for r in candidates]), timings, reasoner_deadline)
        chosen = next((r for r in candidates if r.exemplar_id == match.exemplar_id), None)
        held = exemplar_parts(match.human_parts_on_exemplar, chosen) if chosen is not None else []
        if chosen is None or not held:
            chosen, held = best, list(best.human_parts)
            how = (f"the reasoner found no exemplar whose parts do what {task_text!r} needs ({match.rationale}); "
                   f"held as a {best.object_class} usually is, by the {', '.join(held)}")
            confidence = round(retrieved.confidence * 0.3, 3)
        else:
            how = match.rationale
            confidence = round(retrieved.confidence * match.confidence, 3)
        centres = dict(chosen.part_centres)
        transfer = await self._call("transfer", TRANSFER, TransferRequest(
            points=segment.points_world, normals=segment.normals_world,
            camera_position=segment.camera_position_world, exemplar_id=chosen.exemplar_id,
            part_mapping=[PartPair(query_part=p, exemplar_part=p) for p in centres], query_part_centres=centres,
            up=table_normal(segment), area_parts=held), timings)
        reason = (f"{object_name!r} is unknown to the reasoner; it looks most like {best.exemplar_id} "
                  f"(similarity {best.similarity:.2f}); {how}")
        reply = MatchReply(exemplar_id=chosen.exemplar_id, part_mapping=[], alignment_parts=[],
                           human_parts_on_exemplar=held, confidence=confidence, rationale=reason[:2000],
                           provider=match.provider, model=match.model)
        choice = {"how": "by_shape", "exemplar_class": chosen.object_class, "similarity": round(chosen.similarity, 4),
                  "confidence": confidence, "held_on_exemplar": held, "reason": reason,
                  "ranked": [{"exemplar": r.exemplar_id, "similarity": round(r.similarity, 4)}
                             for r in retrieved.ranked]}
        return reply, transfer, choice

    async def trajectory(self, q_start: np.ndarray, waypoints: list[Waypoint], *, label: str = "",
                         gripper_width_m: float | None = None) -> tuple[PlanTrajectoryReply, str, str]:
        """A toppra trajectory from ``q_start`` through ``waypoints`` (the planner's ``plan_trajectory``),
        with who answered (``service/instance``) and on which key."""
        channel = PLAN_TRAJECTORY
        request = PlanTrajectoryRequest(q_start=q_start, waypoints=waypoints, label=label,
                                        gripper_width_m=gripper_width_m)
        try:
            reply, meta = await self.bus.call_with_meta(channel, request,
                                                        timeout_s=self.timeouts_s.get("plan_trajectory"))
        except BusError as exc:
            raise PipelineError(f"trajectory {label}", exc.code, exc.message, retryable=exc.retryable) from exc
        signature = reply.trajectory.signature  # unsigned: the bridge refuses it (it has the planner's key)
        try:  # a planner-signed answer to somebody else's request, replayed as the answer to this one?
            if signature is not None:
                check_answers(signature, meta.id)  # the bus checked that meta.id is this request's
        except SignatureError as exc:
            raise PipelineError(f"trajectory {label}", ErrorCode.PERMISSION_DENIED, exc.message) from None
        return reply, meta.src, channel.key(self.bus.robot)


def exemplar_parts(names: list[str], exemplar: RetrievedExemplar) -> list[str]:
    """The exemplar's parts that ``names`` (a reasoner's part names) denote: the same name, its
    plural or singular, or a name it begins (``neck`` -> ``neck_cap``)."""
    def same(a: str, b: str) -> bool:
        a, b = a.lower().strip(), b.lower().strip()
        return a == b or a.rstrip("s") == b.rstrip("s") or b.startswith(f"{a}_") or a.startswith(f"{b}_")

    return [p for p in exemplar.part_names if any(same(n, p) for n in names)]


def held_region_mask(segment: SegmentReply, localise: LocaliseReply, human_parts: list[str]) -> np.ndarray:
    """(N,) bool: the points of ``segment``'s coarse regions that the reasoner labelled with one of
    ``human_parts`` (the part localisation of paper Sec. 3.2.2 ii); held slabs along the axis are
    grown along the part into the next slab while its cross-section goes on
    (:func:`shared.held_area.grow_along_part`)."""
    from shared.held_area import grow_along_part

    n = len(segment.points_world)
    slabs, sides = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    labels = {label.region_index: label.part for label in localise.labels}
    for region in segment.regions:
        if labels.get(region.index) in human_parts:
            (sides if region.side else slabs)[np.asarray(region.point_indices, dtype=np.int64)] = True
    lengths = [r.axial_end_m - r.axial_start_m for r in segment.regions if not r.side]
    if slabs.any() and lengths:
        slabs = grow_along_part(np.asarray(segment.points_world), np.asarray(segment.principal_axis_world), slabs,
                                float(np.median(lengths)))
    return slabs | sides


def planner_human_area(transfer_heat: np.ndarray, transfer_area: np.ndarray,
                       held_regions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The human area the planner keeps the hand off: (N,) float32 heat and (N,) bool area.

    The transferred area is the exemplar's contact patch, the size of one hand, where the person's
    palm closes; the regions the reasoner labelled with a held part cover that part as a whole, but
    only as coarsely as slices along the principal axis. The union keeps the robot off both: off the
    rest of a long handle the patch leaves unmarked, and off a part the slices cut badly (a mug's
    handle beside its body) that the transfer marks. The person may hold a held region anywhere,
    so its points get heat 1 in Eq. 1's ``s_heat``; the patch keeps its transferred heat outside."""
    transfer_area = np.asarray(transfer_area, dtype=bool)
    held_regions = np.asarray(held_regions, dtype=bool)
    if transfer_area.shape != held_regions.shape:
        raise ValueError(f"transfer area {transfer_area.shape} and regions {held_regions.shape} differ")
    heat = np.where(held_regions, np.float32(1.0), np.asarray(transfer_heat, dtype=np.float32))
    return heat.astype(np.float32), transfer_area | held_regions


def table_normal(segment: SegmentReply) -> np.ndarray | None:
    """(3,) unit normal of the table perception fitted under the object (toward the camera), or ``None``."""
    plane = segment.table_plane_world
    return None if plane is None else np.asarray(plane[:3], dtype=np.float64)


def grasp_request(segment: SegmentReply, human_heat: np.ndarray, human_area: np.ndarray,
                  spot: HandoverSpot | None = None) -> PlanGraspRequest:
    """The planner's request for the perceived object with a given affordance: (N,) heat in [0, 1]
    and (N,) bool area on ``segment``'s points; the table plane as perception fitted it."""
    spot = spot or HandoverSpot()
    table = None
    if segment.table_plane_world is not None:
        plane = np.asarray(segment.table_plane_world, dtype=np.float64)
        table = TablePlane(normal=plane[:3], offset_m=float(-plane[3]))
    return PlanGraspRequest(points=segment.points_world, normals=segment.normals_world,
                            human_heat=np.asarray(human_heat, np.float32), human_area=np.asarray(human_area, bool),
                            camera_position=segment.camera_position_world, table=table, platform=spot.platform,
                            current_ee_pose=spot.ee_pose)


async def _both(a: Coroutine[Any, Any, A], b: Coroutine[Any, Any, B]) -> tuple[A, B]:
    """Run two stages together; the first failure surfaces at once (whichever stage it is) and the
    other stage is cancelled."""
    try:
        async with asyncio.TaskGroup() as group:
            ta, tb = group.create_task(a), group.create_task(b)
    except BaseExceptionGroup as failed:
        raise failed.exceptions[0] from None
    return ta.result(), tb.result()
