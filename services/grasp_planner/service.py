"""The grasp-planner service process: decode, call the pure planners in a worker thread, encode."""

from __future__ import annotations

import asyncio
import logging
import time
import uuid
from pathlib import Path

import numpy as np
from pydantic import Field

from services.grasp_planner.checks import PlannerInputError, check_pose, check_width
from services.grasp_planner.gripper import FRANKA_HAND
from services.grasp_planner.handover import (
    DEFAULT_PERSON_AXIS,
    HandoverPose,
    handover_pose,
    human_area_centre,
    legged_target,
)
from services.grasp_planner.kinematics import panda
from services.grasp_planner.permit import PermitConfig, permit_workspace
from services.grasp_planner.planning import GraspPlan, GraspQuery, PlannerConfig, plan_grasps
from services.grasp_planner.scorers import SCORERS, GraspScorer, ScorerUnavailable, make_scorer
from services.grasp_planner.selection import Weights
from services.grasp_planner.synthetic import box_on_table_query
from services.grasp_planner.trajectory import TrajectoryPlan, WaypointSpec, plan_trajectory
from shared.bus import RequestContext
from shared.errors import ErrorCode
from shared.robot import DEFAULT_HANDOVER_POSITION_M, PANDA_JOINT_NAMES, PREGRASP_OFFSET_M
from shared.service import Service, handles
from shared.settings import BusSettings, EnvSettings
from shared.signing import Signer
from shared.wire.bridge import ServoPermit
from shared.wire.common import JointTrajectory
from shared.wire.planner import (
    GraspCounts,
    PlanGraspReply,
    PlanGraspRequest,
    PlanHandoverReply,
    PlanHandoverRequest,
    PlanTrajectoryReply,
    PlanTrajectoryRequest,
)

log = logging.getLogger(__name__)


class GraspPlannerSettings(EnvSettings):
    """``AFT_GRASP_SCORER`` (analytic or an installed plug-in), ``AFT_GRASP_PREGRASP_OFFSET_M``,
    ``AFT_GRASP_MAX_IK_CHECKS`` (candidates checked for reachability per request), and the fixed-base
    handover defaults ``AFT_GRASP_HANDOVER_POSITION`` / ``AFT_GRASP_PERSON_AXIS`` (x,y,z)."""

    ENV_PREFIX = "AFT_GRASP_"
    scorer: str = "analytic"
    pregrasp_offset_m: float = Field(default=PREGRASP_OFFSET_M, gt=0.0, le=0.3)
    max_ik_checks: int = Field(default=60, ge=1, le=1000)
    handover_position: list[float] = Field(default_factory=lambda: DEFAULT_HANDOVER_POSITION_M.tolist(),
                                           min_length=3, max_length=3)
    person_axis: list[float] = Field(default_factory=lambda: DEFAULT_PERSON_AXIS.tolist(), min_length=3, max_length=3)
    #: The planner's private key, PEM, mode 0600 (``AFT_GRASP_SIGNING_KEY``): it signs every trajectory;
    #: the robot bridge runs only trajectories signed by it.
    signing_key: Path | None = None
    #: The servo permit's sphere around the handover pose (``AFT_GRASP_SERVO_RADIUS_M``, clipped to the
    #: reach) and its longest validity (``AFT_GRASP_SERVO_MAX_VALID_S``), see :mod:`.permit`.
    servo_radius_m: float = Field(default=PermitConfig.radius_m, gt=0.0, le=0.6)
    servo_max_valid_s: float = Field(default=PermitConfig.max_valid_for_s, gt=0.0, le=600.0)


def _warm_up(scorer: GraspScorer) -> None:
    """Import toppra and plan grasps once on a synthetic 6 x 4 x 10 cm box (the stage bench's), which
    builds this worker thread's Panda model, so that the first request finds every step's code
    run and its memory in the heap (the first plan after ``up`` faulted 380-1,800 fresh pages here
    with this plan in :meth:`GraspPlannerService.warm_up`, 3,000-6,300 with it in setup or without it)."""
    import toppra  # noqa: F401

    plan_grasps(box_on_table_query(), scorer=scorer, config=PlannerConfig(top_k=10))


def _handover(req: PlanHandoverRequest, settings: GraspPlannerSettings) -> HandoverPose:
    centre = human_area_centre(req.object_points, req.human_area, req.human_centre)
    if req.platform == "legged":
        if req.palm_position is None:
            raise PlannerInputError(ErrorCode.MISSING_FIELD, "the legged platform needs palm_position",
                                    {"field": "palm_position"})
        if req.current_ee_pose is None and req.handover_position is None:
            raise PlannerInputError(ErrorCode.MISSING_FIELD,
                                    "the legged platform needs current_ee_pose or handover_position",
                                    {"field": "current_ee_pose"})
        ee = None if req.current_ee_pose is None else check_pose(req.current_ee_pose, "current_ee_pose")[:3, 3]
        position, direction = legged_target(req.palm_position, ee if ee is not None else req.palm_position,
                                            req.standoff_m, req.handover_position)
        return handover_pose(req.T_world_grasp, req.object_points, centre, position, direction,
                             constraints=req.constraints)
    position = np.asarray(settings.handover_position if req.handover_position is None else req.handover_position)
    axis = np.asarray(settings.person_axis if req.person_axis is None else req.person_axis)
    return handover_pose(req.T_world_grasp, req.object_points, centre, position, axis, kin=panda(),
                         q_seed=req.q_seed, constraints=req.constraints)


def _trajectory(req: PlanTrajectoryRequest) -> TrajectoryPlan:
    if req.gripper_width_m is not None:
        check_width(req.gripper_width_m, FRANKA_HAND.max_width_m)
    waypoints = [WaypointSpec(w.label, w.T_world_grasp, w.q, w.linear) for w in req.waypoints]
    return plan_trajectory(req.q_start, waypoints, panda(), velocity_scale=req.velocity_scale,
                           acceleration_scale=req.acceleration_scale, sample_dt_s=req.sample_dt_s)


class GraspPlannerService(Service):
    """Grasp planner: candidates, Eq. 1 selection, reachability, handover pose, trajectories."""

    name = "grasp-planner"
    settings_model = GraspPlannerSettings
    scorer: GraspScorer | None = None

    def __init__(self, bus_settings: BusSettings | None = None, settings: EnvSettings | None = None) -> None:
        super().__init__(bus_settings, settings)
        key = self.planner_settings.signing_key
        self.signer = Signer.from_file(key) if key else None

    @property
    def planner_settings(self) -> GraspPlannerSettings:
        assert isinstance(self.settings, GraspPlannerSettings)
        return self.settings

    async def setup(self) -> None:
        name = self.planner_settings.scorer
        try:
            self.scorer = make_scorer(name)
        except (KeyError, ScorerUnavailable) as exc:
            raise RuntimeError(f"grasp scorer {name!r} cannot be used: {exc} "
                               f"(available: {', '.join(SCORERS.names())})") from exc

    async def warm_up(self) -> None:
        assert self.scorer is not None
        try:
            await asyncio.to_thread(_warm_up, self.scorer)
        except Exception:  # a warm-up must never keep the service from serving
            log.warning("warm-up failed; the first request will be slower", exc_info=True)

    def health_details(self) -> dict[str, str]:
        return {"scorer": self.scorer.name if self.scorer else "none",
                "signing_key": self.signer.key_id if self.signer else "none: trajectories unsigned"}

    @handles("plan_grasp")
    async def plan_grasp(self, request: PlanGraspRequest, ctx: RequestContext) -> PlanGraspReply:
        assert self.scorer is not None
        s = self.planner_settings
        table = None if request.table is None else (request.table.normal, request.table.offset_m)
        w = request.weights
        query = GraspQuery(request.points, request.normals, request.human_heat, request.human_area,
                           request.camera_position, table=table, scene_points=request.scene_points,
                           platform=request.platform, T_world_ee=request.current_ee_pose)
        config = PlannerConfig(weights=Weights(w.w_heat, w.w_dist, w.w_feas, w.free_first, w.clearance_m),
                               max_candidates=request.max_candidates, top_k=request.top_k, seed=request.seed,
                               pregrasp_offset_m=s.pregrasp_offset_m, max_ik_checks=s.max_ik_checks)
        plan: GraspPlan = await asyncio.to_thread(plan_grasps, query, scorer=self.scorer, config=config)
        counts = GraspCounts(n_sampled=plan.n_sampled, n_rejected=plan.n_rejected, n_ranked=plan.n_ranked,
                             n_ik_checked=plan.n_ik_checked, n_unreachable=plan.n_unreachable)
        return PlanGraspReply(T_world_grasp=plan.T_world_grasp, width_m=plan.width_m, s_heat=plan.s_heat,
                              d_human=plan.d_human, q=plan.q, J=plan.J, full_antipodal=plan.full_antipodal,
                              task_compliant=plan.task_compliant, human_overlap=plan.human_overlap,
                              q_grasp=plan.q_grasp, q_pregrasp=plan.q_pregrasp, counts=counts,
                              scorer=self.scorer.name, timings_ms=plan.timings_ms)

    @handles("plan_handover")
    async def plan_handover(self, request: PlanHandoverRequest, ctx: RequestContext) -> PlanHandoverReply:
        t0 = time.perf_counter()
        pose = await asyncio.to_thread(_handover, request, self.planner_settings)
        return PlanHandoverReply(T_world_grasp_at_handover=pose.T_world_grasp,
                                 T_world_object_delta=pose.T_world_object_delta, object_centre=pose.object_centre,
                                 facing_direction=pose.facing_direction, person_direction=pose.person_direction,
                                 facing_error_deg=pose.facing_error_deg, reachable=pose.reachable, q_handover=pose.q,
                                 faces=pose.faces, servo_permit=self._servo_permit(request, pose, ctx),
                                 constraint_margin_deg=(pose.constraint_margin_deg if request.constraints
                                                        else None),
                                 timings_ms={"total_ms": (time.perf_counter() - t0) * 1e3})

    def _servo_permit(self, request: PlanHandoverRequest, pose: HandoverPose, ctx: RequestContext
                      ) -> ServoPermit | None:
        """The permit asked for (fixed base, reachable pose), signed as the answer to this request."""
        if request.servo_plan_id is None or self.signer is None or request.platform != "fixed" or not pose.reachable:
            return None
        s = self.planner_settings
        config = PermitConfig(radius_m=s.servo_radius_m, max_valid_for_s=s.servo_max_valid_s)
        space = permit_workspace(pose.T_world_grasp, request.object_points, request.T_world_grasp, config)
        if space is None:
            return None
        valid_until_ns = time.time_ns() + int(min(request.servo_valid_for_s, config.max_valid_for_s) * 1e9)
        permit = ServoPermit(plan_id=request.servo_plan_id, centre_world=space.centre_world, radius_m=space.radius_m,
                             z_min_m=space.z_min_m, valid_until_ns=valid_until_ns)
        return self.signer.signed(permit, valid_until_ns=valid_until_ns, request_id=ctx.meta.id[:64])

    @handles("plan_trajectory")
    async def plan_trajectory(self, request: PlanTrajectoryRequest, ctx: RequestContext) -> PlanTrajectoryReply:
        t0 = time.perf_counter()
        plan = await asyncio.to_thread(_trajectory, request)
        trajectory = JointTrajectory(plan_id=uuid.uuid4().hex, joint_names=list(PANDA_JOINT_NAMES), t_s=plan.t_s,
                                     q=plan.q, qd=plan.qd, qdd=plan.qdd,
                                     valid_until_ns=time.time_ns() + int(request.valid_for_s * 1e9),
                                     gripper_width_m=request.gripper_width_m, label=request.label)
        if self.signer is not None:  # signed as the answer to this request: the bridge runs it only on its plans
            trajectory = self.signer.signed(trajectory, valid_until_ns=trajectory.valid_until_ns,
                                            request_id=ctx.meta.id[:64])
        return PlanTrajectoryReply(trajectory=trajectory, waypoint_labels=plan.labels,
                                   waypoint_t_s=plan.waypoint_t_s, waypoint_q=plan.waypoint_q,
                                   timings_ms={"total_ms": (time.perf_counter() - t0) * 1e3})
