"""The servo permit's workspace on known answers, the permit the service signs with its key, and the
pipeline's check that the permit answers its own request."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.permit import PermitConfig, permit_workspace
from services.grasp_planner.service import GraspPlannerService, GraspPlannerSettings
from services.grasp_planner.synthetic import box_cloud
from shared.bus import RequestContext
from shared.channels import PLAN_HANDOVER
from shared.errors import ErrorCode
from shared.messages import Meta
from shared.pipeline import PipelineError
from shared.signing import SignatureError, Verifier, write_keypair
from shared.wire.planner import PlanHandoverRequest
from tests.helpers import replaying_planner


def at(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


#: A 10 cm column standing on a table at z = 0, grasped at its top.
COLUMN = np.array([[0.4, 0.0, 0.0], [0.4, 0.0, 0.05], [0.4, 0.0, 0.1]])
GRASP = at(0.4, 0.0, 0.1)


def test_the_sphere_is_the_stated_radius_within_reach_and_the_floor_keeps_the_object_above_the_table():
    space = permit_workspace(at(0.5, 0.0, 0.45), COLUMN, GRASP)
    assert space is not None
    np.testing.assert_allclose(space.centre_world, [0.5, 0.0, 0.45])
    assert space.radius_m == pytest.approx(0.25)
    assert space.z_min_m == pytest.approx(0.0 + 0.05 + 0.1)  # table + clearance + the object's extent from the TCP


def test_the_reach_clips_the_sphere_and_leaves_no_permit_at_its_edge():
    near_edge = permit_workspace(at(0.85, 0.0, 0.333), COLUMN, GRASP)  # 0.85 m from the shoulder
    assert near_edge is not None and near_edge.radius_m == pytest.approx(0.855 + 0.107 - 0.85)
    assert permit_workspace(at(0.94, 0.0, 0.333), COLUMN, GRASP) is None  # 2 cm of room < 5 cm
    assert permit_workspace(at(0.5, 0.0, 0.12), COLUMN, GRASP) is None  # the pose itself under the floor
    assert permit_workspace(at(0.5, 0.0, 0.45), COLUMN, GRASP, PermitConfig(radius_m=0.1)).radius_m == 0.1


def handover_request(**kw) -> PlanHandoverRequest:
    cloud = box_cloud((0.06, 0.04, 0.10), n_points=600)
    T = at(0.0, 0.0, 0.0)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # from above
    T[:3, 3] = cloud.points.mean(axis=0) + np.array([0.0, 0.0, 0.03])
    return PlanHandoverRequest(T_world_grasp=T, object_points=cloud.points, human_area=cloud.points[:, 2] < 0.05,
                               **kw)


async def test_the_planner_signs_a_permit_for_the_plan_asked_as_the_answer_to_the_request(tmp_path):
    private, public = write_keypair(tmp_path, "planner")
    svc = GraspPlannerService(settings=GraspPlannerSettings(signing_key=private, servo_max_valid_s=90.0))
    meta = Meta(schema="aft.PlanHandoverRequest", version=1, id="req-1", src="robot-bridge/1")
    ctx = RequestContext(meta=meta, key="aft/r1/grasp-planner/rpc/plan_handover")
    reply = await svc.plan_handover(handover_request(servo_plan_id="h7", servo_valid_for_s=600.0), ctx)
    permit = reply.servo_permit
    assert reply.reachable and permit is not None and permit.plan_id == "h7"
    np.testing.assert_allclose(permit.centre_world, reply.T_world_grasp_at_handover[:3, 3])
    assert permit.signature is not None and permit.signature.request_id == "req-1"
    assert permit.valid_until_ns - permit.signature.t_ns == pytest.approx(90e9, abs=1e8)  # capped by the planner
    assert Verifier.from_files([public]).verify(permit).key_id == svc.signer.key_id
    forged = permit.model_copy(update={"radius_m": 0.6})  # a wider sphere than signed
    with pytest.raises(SignatureError) as err:
        Verifier.from_files([public]).verify(forged)
    assert err.value.code == ErrorCode.SIGNATURE_INVALID
    assert (await svc.plan_handover(handover_request(), ctx)).servo_permit is None  # not asked
    unsigned = GraspPlannerService(settings=GraspPlannerSettings())
    assert (await unsigned.plan_handover(handover_request(servo_plan_id="h7"), ctx)).servo_permit is None


async def test_a_permit_answering_another_request_is_refused_by_the_pipeline(tmp_path, router_endpoint):
    """A permit recorded as the answer to one request and replayed to another (anyone may ask the
    planner for one) is ``PERMISSION_DENIED`` before the bridge's plan carries it."""
    private, _ = write_keypair(tmp_path, "planner")
    svc = GraspPlannerService(settings=GraspPlannerSettings(signing_key=private))
    async with replaying_planner(router_endpoint, "plan_handover", svc.plan_handover) as pipeline:
        request = handover_request(servo_plan_id="h7")
        first = await pipeline._call("handover_pose", PLAN_HANDOVER, request, {},
                                     signed_answer="servo_permit")
        assert first.servo_permit is not None
        with pytest.raises(PipelineError) as err:
            await pipeline._call("handover_pose", PLAN_HANDOVER, request, {},
                                 signed_answer="servo_permit")
        assert err.value.code == "PERMISSION_DENIED" and "answer to request" in err.value.message
