"""The motion a plan implies, for viewers (the ROS 2 role, Rerun): one planner trajectory from the
robot's configuration (else the pre-grasp one) through pregrasp, grasp and lift to the handover pose."""

from __future__ import annotations

import numpy as np

from shared.pipeline import Pipeline, PipelineError, PlanResult
from shared.robot import lift_pose
from shared.wire.planner import PlanTrajectoryReply, Waypoint


def plan_waypoints(result: PlanResult, with_pregrasp: bool) -> list[Waypoint]:
    """Grasp and lift along straight lines, then the handover pose in joint space; the planner's
    pre-grasp configuration first when ``with_pregrasp``."""
    T_grasp = result.T_world_grasp
    waypoints = [Waypoint(label="grasp", T_world_grasp=T_grasp, linear=True),
                 Waypoint(label="lift", T_world_grasp=lift_pose(T_grasp), linear=True),
                 Waypoint(label="handover", T_world_grasp=np.asarray(result.handover.T_world_grasp_at_handover),
                          linear=False)]
    if with_pregrasp and result.grasp.q_pregrasp is not None:
        waypoints.insert(0, Waypoint(label="pregrasp", q=np.asarray(result.grasp.q_pregrasp[0])))
    return waypoints


async def plan_preview(pipeline: Pipeline, result: PlanResult, q_now: np.ndarray | None = None) -> PlanTrajectoryReply:
    """The planner's trajectory for ``result`` from ``q_now`` (7,) rad, or from the pre-grasp
    configuration; a leg the arm cannot follow in a straight line is planned in joint space."""
    g = result.grasp
    if q_now is None and g.q_pregrasp is None:
        raise PipelineError("trajectory", "NO_START", "no current joint state and no pre-grasp configuration")
    q_start = np.asarray(q_now if q_now is not None else g.q_pregrasp[0], dtype=np.float64)
    waypoints = plan_waypoints(result, with_pregrasp=q_now is not None)
    try:
        reply, _, _ = await pipeline.trajectory(q_start, waypoints, label="preview")
    except PipelineError:
        reply, _, _ = await pipeline.trajectory(q_start, [w.model_copy(update={"linear": False}) for w in waypoints],
                                                label="preview")
    return reply
