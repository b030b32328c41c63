"""The robot bridge's default plan source: its motion policy around the pipeline.

:class:`PipelinePlanSource` asks the pipeline (:mod:`shared.pipeline`) for the grasp and the handover
pose, then the planner's ``plan_trajectory`` for each leg: approach (to the pre-grasp, the hand
open), grasp, lift (:data:`shared.robot.LIFT_M` straight up), to the person; at the handover,
present, then retreat to the first of :func:`retreat_poses` the arm reaches. A straight-line leg
the arm cannot follow within its limits is planned in joint space. With object-state constraints
(the pipeline's, made for the grasp: a full mug upright), the turn to the person and the
presentation go in a straight line too, with the orientation slerped between two poses that keep
them (a joint-space path may tip the mug on the way; the tree checks every leg). On the fixed
base the plan carries the planner's signed servo permit around the handover pose it planned (toward
where the request says the person stands, else at :data:`shared.robot.DEFAULT_HANDOVER_POSITION_M`),
so the tree follows the hand while it presents; the legged platform presents once, planned to the
hand it sees.
Imports only ``shared/`` and the tree's context: the bridge stands on the kernel alone.
"""

from __future__ import annotations

import logging

import numpy as np

from services.robot_bridge.context import TreeConfig
from shared.bus import Caller
from shared.channels import PLAN_HANDOVER
from shared.errors import ErrorCode
from shared.object_state import held_object
from shared.pipeline import HandoverSpot, Pipeline, PipelineError, PlanResult
from shared.robot import FRANKA_HAND, PREGRASP_OFFSET_M, RETREAT_OFFSET_M, lift_pose, offset_along_approach
from shared.wire.bridge import HandoverMotion, HandoverPlan, PlannedMotion, PlanRequest
from shared.wire.planner import PlanHandoverRequest, PlanTrajectoryReply, PlanTrajectoryRequest, Waypoint

log = logging.getLogger(__name__)

#: Planner codes after which a straight-line leg is retried as a joint-space one.
STRAIGHT_LINE_FAILURES = frozenset({"JOINT_LIMITS", "UNREACHABLE", "TRAJECTORY_FAILED"})
#: How long the servo permit is asked for, s: the plan's trajectories are valid this long (the turn to
#: the person starts within it), then the tree follows the hand at most its hand and release timeouts.
SERVO_PERMIT_S = (PlanTrajectoryRequest.model_fields["valid_for_s"].default + TreeConfig.hand_timeout_s
                  + TreeConfig.release_timeout_s)


def retreat_poses(T_present: np.ndarray, back_m: float = RETREAT_OFFSET_M) -> list[np.ndarray]:
    """Where the open hand may go from the handover pose ``T_present`` (4, 4), in order of preference:
    ``back_m`` back along its approach axis, half that, ``back_m`` level toward the robot's base (the
    world origin), ``back_m`` straight up; the orientation is kept. (A presentation near the edge of
    the workspace may leave no room behind the hand.)"""
    toward_base = -np.array([T_present[0, 3], T_present[1, 3], 0.0])
    toward_base /= max(float(np.linalg.norm(toward_base)), 1e-9)
    poses = [offset_along_approach(T_present, back_m), offset_along_approach(T_present, back_m / 2)]
    for direction in (toward_base, np.array([0.0, 0.0, 1.0])):
        T = np.array(T_present, dtype=np.float64)
        T[:3, 3] += back_m * direction
        poses.append(T)
    return poses


class PipelinePlanSource:
    """The robot bridge's plan source over the bus (``AFT_BRIDGE_PLAN_SOURCE`` default): the pipeline
    for grasp and handover pose, the planner's ``plan_trajectory`` for the chained motions (so every
    trajectory comes from the grasp planner's key); ``servo_permit_s``: how long the servo permit
    is asked for."""

    def __init__(self, bus: Caller, platform: str = "fixed", servo_permit_s: float = SERVO_PERMIT_S) -> None:
        self.pipeline = Pipeline(bus)
        self.platform = platform
        self.servo_permit_s = servo_permit_s
        self._results: dict[str, PlanResult] = {}

    async def plan(self, request: PlanRequest) -> HandoverPlan:
        spot = HandoverSpot(position=request.person_position_world, platform=self.platform)
        follow = self.platform == "fixed"
        result = await self.pipeline.plan(request.frame, request.object_name, request.task, spot,
                                          allow_compromise=request.allow_compromise,
                                          servo_plan_id=request.handover_id if follow else None,
                                          servo_valid_for_s=self.servo_permit_s)
        g, width = result.grasp, float(result.grasp.width_m[0])
        T_grasp = result.T_world_grasp
        q_pre = None if g.q_pregrasp is None else np.asarray(g.q_pregrasp[0])
        keep_state = bool(result.constraints)
        approach_wp = (Waypoint(label="pregrasp", q=q_pre) if q_pre is not None else
                       Waypoint(label="pregrasp", T_world_grasp=offset_along_approach(T_grasp, PREGRASP_OFFSET_M),
                                linear=False))
        legs: list[tuple[str, Waypoint, float | None]] = [
            ("approach", approach_wp, FRANKA_HAND.max_width_m),
            ("grasp", Waypoint(label="grasp", T_world_grasp=T_grasp, linear=True), width),
            ("lift", Waypoint(label="lift", T_world_grasp=lift_pose(T_grasp), linear=True), None),
            ("to_person", Waypoint(label="handover", T_world_grasp=np.asarray(
                result.handover.T_world_grasp_at_handover), linear=keep_state), None),
        ]
        q = np.asarray(request.q_start, dtype=np.float64)
        trajectories = {}
        source = key = ""
        for name, waypoint, gripper in legs:
            reply, source, key = await self._leg(q, waypoint, name, gripper)
            trajectories[name] = reply.trajectory
            q = np.asarray(reply.trajectory.q[-1])
        plan_id = request.handover_id
        self._results[plan_id] = result
        if result.constraints_missing:
            log.warning("object-state constraints not kept (parts not located): %s",
                        "; ".join(result.constraints_missing))
        return HandoverPlan(plan_id=plan_id, T_world_grasp=T_grasp, width_m=width,
                            T_world_handover=np.asarray(result.handover.T_world_grasp_at_handover),
                            source=source, key=key, details={"exemplar": str(result.match.exemplar_id),
                                                             "human_parts": ",".join(result.task.human_parts)},
                            task_compliant=result.task_compliant, robot_holds=result.robot_holds,
                            held=held_object(T_grasp, result.segment.points_world, result.human_area),
                            constraints=result.constraints, servo_permit=result.handover.servo_permit, **trajectories)

    async def plan_handover(self, plan: HandoverPlan, q_start: np.ndarray, hand_world: np.ndarray) -> HandoverMotion:
        result = self._results.get(plan.plan_id)
        if result is None:
            raise PipelineError("handover_pose", ErrorCode.UNKNOWN_PLAN,
                                f"no plan {plan.plan_id} was made by this source")
        timings: dict[str, float] = {}
        spot = (HandoverSpot(palm=hand_world, platform="legged") if self.platform == "legged"
                else HandoverSpot(position=hand_world))
        handover = await self.pipeline._call("handover_pose", PLAN_HANDOVER, PlanHandoverRequest(
            T_world_grasp=plan.T_world_grasp, object_points=result.segment.points_world,
            human_area=result.human_area, platform=spot.platform, handover_position=spot.position,
            palm_position=spot.palm, q_seed=q_start, constraints=plan.constraints), timings)
        T_present = np.asarray(handover.T_world_grasp_at_handover)
        present, source, key = await self._leg(
            q_start, Waypoint(label="present", T_world_grasp=T_present, linear=bool(plan.constraints)), "present",
            None)
        q_present = np.asarray(present.trajectory.q[-1])
        options = retreat_poses(T_present)
        for k, T_retreat in enumerate(options):
            try:
                leg = Waypoint(label="retreat", T_world_grasp=T_retreat, linear=True)
                retreat, _, _ = await self._leg(q_present, leg, "retreat", FRANKA_HAND.max_width_m)
                break
            except PipelineError as exc:
                if exc.code not in STRAIGHT_LINE_FAILURES or k == len(options) - 1:
                    raise
                log.info("retreat %d of %d out of reach (%s); trying the next", k + 1, len(options), exc.code)
        return HandoverMotion(present=present.trajectory, retreat=retreat.trajectory, T_world_handover=T_present,
                              source=source, key=key)

    async def _leg(self, q_start: np.ndarray, waypoint: Waypoint, label: str,
                   gripper_width_m: float | None) -> tuple[PlanTrajectoryReply, str, str]:
        """One leg; a straight-line leg the arm cannot follow within its limits is planned in joint space."""
        try:
            return await self.pipeline.trajectory(q_start, [waypoint], label=label, gripper_width_m=gripper_width_m)
        except PipelineError as exc:
            if not waypoint.linear or exc.code not in STRAIGHT_LINE_FAILURES:
                raise
            log.info("%s: no straight line within the limits (%s); planning it in joint space", label, exc.code)
            return await self.pipeline.trajectory(q_start, [waypoint.model_copy(update={"linear": False})],
                                                  label=label, gripper_width_m=gripper_width_m)

    async def plan_motion(self, q_start: np.ndarray, q_goal: np.ndarray, label: str) -> PlannedMotion:
        """The rest of an interrupted motion: a joint-space trajectory from ``q_start`` to ``q_goal``."""
        reply, source, key = await self.pipeline.trajectory(
            np.asarray(q_start, dtype=np.float64), [Waypoint(label=label, q=np.asarray(q_goal, dtype=np.float64))],
            label=label)
        return PlannedMotion(trajectory=reply.trajectory, source=source, key=key)
