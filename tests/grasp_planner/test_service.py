"""The three RPCs served over a real zenoh router, and their coded errors on the wire."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from services.grasp_planner.service import GraspPlannerService, GraspPlannerSettings
from services.grasp_planner.synthetic import box_cloud
from shared.bus import Bus, RemoteError
from shared.channels import rpc
from shared.errors import ErrorCode
from shared.messages import encode
from shared.robot import PANDA_READY_Q
from shared.wire.bridge import PoseConstraint
from shared.wire.planner import PlanGraspRequest, PlanHandoverRequest, PlanTrajectoryRequest, Waypoint
from tests.helpers import client_settings, peer_settings, running, spawn, stop_process, wait_healthy

PLAN_GRASP = rpc("grasp-planner", "plan_grasp")
PLAN_HANDOVER = rpc("grasp-planner", "plan_handover")
PLAN_TRAJECTORY = rpc("grasp-planner", "plan_trajectory")


def grasp_request(**kw) -> PlanGraspRequest:
    cloud = box_cloud((0.06, 0.04, 0.10), n_points=1500)
    area = cloud.points[:, 2] < 0.05
    fields = dict(points=cloud.points, normals=cloud.normals, human_heat=area.astype(np.float32), human_area=area,
                  camera_position=cloud.camera_position, top_k=3)
    return PlanGraspRequest(**{**fields, **kw})


async def remote_code(bus: Bus, channel, request) -> str:
    with pytest.raises(RemoteError) as err:
        await bus.call(channel, request, timeout_s=10.0)
    return err.value.code


async def test_grasp_handover_trajectory_over_the_router(router_endpoint):
    async with (running(GraspPlannerService, peer_settings(router_endpoint), GraspPlannerSettings()),
                await Bus.open(client_settings(router_endpoint)) as bus):
        await wait_healthy(bus, "grasp-planner")
        request = grasp_request()
        grasp = await bus.call(PLAN_GRASP, request, timeout_s=10.0)
        assert grasp.T_world_grasp.shape == (3, 4, 4) and grasp.q_grasp.shape == (3, 7)
        assert grasp.scorer == "analytic" and grasp.counts.n_sampled > 0
        assert set(grasp.counts.n_rejected) >= {"width", "friction", "collision", "table", "occlusion"}
        assert np.all(np.diff(grasp.J) >= 0)
        assert np.allclose(grasp.J, grasp.s_heat + 0.05 * (1 - grasp.d_human) + (1 - grasp.q))
        # the person holds the lower half: the chosen grasp leaves it free and is the top one
        assert grasp.s_heat[0] == 0.0 and grasp.T_world_grasp[0, 2, 3] > 0.06

        T = grasp.T_world_grasp[0]
        handover = await bus.call(PLAN_HANDOVER, PlanHandoverRequest(
            T_world_grasp=T, object_points=request.points, human_area=request.human_area,
            q_seed=grasp.q_grasp[0]), timeout_s=10.0)
        assert handover.reachable and handover.facing_error_deg < 1.0
        assert np.allclose(handover.person_direction, [1.0, 0.0, 0.0])
        assert handover.constraint_margin_deg is None  # none asked for
        # the person's part is the lower half: kept upright, it cannot be turned to face them
        upright = PoseConstraint(kind="upright", bound_deg=15.0, axis_grip=T[:3, :3].T @ [0.0, 0.0, 1.0])
        assert await remote_code(bus, PLAN_HANDOVER, PlanHandoverRequest(
            T_world_grasp=T, object_points=request.points, human_centre=request.points.mean(axis=0) - [0, 0, 0.03],
            constraints=[upright])) == ErrorCode.OBJECT_STATE

        lift = T.copy()
        lift[2, 3] += 0.1
        waypoints = [Waypoint(label="pregrasp", q=grasp.q_pregrasp[0]), Waypoint(label="grasp", T_world_grasp=T),
                     Waypoint(label="lift", T_world_grasp=lift),
                     Waypoint(label="handover", q=handover.q_handover)]
        reply = await bus.call(PLAN_TRAJECTORY, PlanTrajectoryRequest(
            q_start=PANDA_READY_Q, waypoints=waypoints, gripper_width_m=float(grasp.width_m[0]), label="handover"),
            timeout_s=10.0)
        traj = reply.trajectory
        assert traj.joint_names[0] == "panda_joint1" and traj.q.shape[1] == 7
        assert traj.valid_until_ns > 0 and len(traj.plan_id) == 32
        assert reply.waypoint_labels == ["pregrasp", "grasp", "lift", "handover"]
        assert np.all(np.abs(traj.qd) <= 0.5 * np.array([2.175] * 4 + [2.61] * 3) + 1e-9)

        # coded errors
        empty = grasp_request(points=np.zeros((0, 3), np.float32), normals=np.zeros((0, 3), np.float32),
                              human_heat=np.zeros(0, np.float32), human_area=np.zeros(0, bool))
        assert await remote_code(bus, PLAN_GRASP, empty) == ErrorCode.CLOUD_TOO_SMALL
        short = grasp_request(human_area=request.human_area[:-5])
        assert await remote_code(bus, PLAN_GRASP, short) == ErrorCode.LENGTH_MISMATCH
        assert await remote_code(bus, PLAN_GRASP, grasp_request(platform="legged")) == ErrorCode.MISSING_FIELD
        unnormalised = T.copy()
        unnormalised[:3, :3] *= 1.05
        assert await remote_code(bus, PLAN_HANDOVER, PlanHandoverRequest(
            T_world_grasp=unnormalised, object_points=request.points,
            human_area=request.human_area)) == ErrorCode.INVALID_POSE
        assert await remote_code(bus, PLAN_TRAJECTORY, PlanTrajectoryRequest(
            q_start=PANDA_READY_Q, waypoints=waypoints[:1],
            gripper_width_m=0.12)) == ErrorCode.WIDTH_OUT_OF_RANGE
        # NaN never reaches the handler: the bus refuses it at the wire
        nan_points = request.points.copy()
        nan_points[0, 0] = np.nan
        payload = encode(PlanGraspRequest.model_construct(**{**request.__dict__, "points": nan_points}))
        with pytest.raises(RemoteError) as err:
            await bus.request_raw(PLAN_GRASP.key(bus.robot), payload, 5.0)
        assert err.value.code == "INVALID_ARGUMENT" and "NaN" in str(err.value)


async def test_service_runs_as_its_own_process(router_endpoint):
    proc = spawn("services.grasp_planner", peer_settings(router_endpoint), env={"AFT_GRASP_SCORER": "analytic"})
    try:
        async with await Bus.open(client_settings(router_endpoint), "test") as bus:
            await wait_healthy(bus, "grasp-planner", timeout_s=30.0)
            goal = PANDA_READY_Q + 0.2
            reply = await bus.call(PLAN_TRAJECTORY, PlanTrajectoryRequest(
                q_start=PANDA_READY_Q, waypoints=[Waypoint(label="home", q=goal)]), timeout_s=10.0)
            assert np.allclose(reply.trajectory.q[-1], goal, atol=1e-6)
    finally:
        assert stop_process(proc) == 0


def test_unknown_scorer_fails_at_start():
    svc = GraspPlannerService(settings=GraspPlannerSettings(scorer="no-such-scorer"))
    with pytest.raises(RuntimeError, match="no-such-scorer"):
        asyncio.run(svc.setup())
