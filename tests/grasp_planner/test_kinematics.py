"""Panda FK/IK from the example-robot-data URDF; reachability in plan_grasps."""

from __future__ import annotations

import numpy as np

from services.grasp_planner.kinematics import panda_urdf_path
from services.grasp_planner.planning import GraspQuery, PlannerConfig, plan_grasps, reach_grasp
from services.grasp_planner.synthetic import box_cloud
from shared.robot import PANDA_JOINT_NAMES, PANDA_READY_Q, offset_along_approach
from tests.grasp_planner.conftest import TABLE


def test_model_is_the_seven_joint_arm_with_the_tcp(kin):
    assert panda_urdf_path().name == "panda.urdf"
    assert kin.joint_names == list(PANDA_JOINT_NAMES) and kin.model.nq == 7
    T = kin.fk(PANDA_READY_Q)
    # ready pose: flange 0.107 below link 7 and TCP 0.1034 further, pointing down
    assert np.allclose(T[:3, 3], [0.3069, 0.0, 0.4866], atol=1e-3)
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-5)
    assert np.allclose(kin.velocity_limits, [2.175] * 4 + [2.61] * 3)


def test_ik_reaches_sampled_reachable_poses(kin):
    rng = np.random.default_rng(7)
    for _ in range(20):
        q_true = np.clip(PANDA_READY_Q + rng.uniform(-0.6, 0.6, 7), kin.lower, kin.upper)
        target = kin.fk(q_true)
        res = kin.ik(target)
        assert res.success
        assert kin.within_limits(res.q)
        reached = kin.fk(res.q)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-3
        assert np.arccos(np.clip((np.trace(reached[:3, :3].T @ target[:3, :3]) - 1) / 2, -1, 1)) < 1e-2


def test_ik_reports_unreachable_poses(kin):
    far = np.eye(4)
    far[:3, 3] = [1.4, 0.0, 0.3]
    res = kin.ik(far)
    assert not res.success and res.position_error_m > 0.1
    assert kin.within_limits(res.q)
    grasp = np.eye(4)
    grasp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    grasp[:3, 3] = [0.5, 0.0, 0.05]
    q_pre, q_grasp = reach_grasp(kin, grasp, 0.10)
    assert np.allclose(kin.fk(q_pre)[:3, 3], offset_along_approach(grasp, 0.10)[:3, 3], atol=1e-3)
    assert np.allclose(kin.fk(q_pre)[:3, 3], [0.5, 0.0, 0.15], atol=1e-3)
    assert np.allclose(kin.fk(q_grasp)[:3, 3], grasp[:3, 3], atol=1e-3)


def test_grasps_out_of_reach_are_dropped_and_counted(scorer, kin):
    cloud = box_cloud((0.06, 0.04, 0.10), centre_xy=(1.3, 0.0), camera=np.array([0.8, -0.45, 0.55]))
    n = len(cloud.points)
    plan = plan_grasps(GraspQuery(cloud.points, cloud.normals, np.zeros(n, np.float32), np.zeros(n, bool),
                                  cloud.camera_position, table=TABLE), scorer=scorer, kin=kin,
                       config=PlannerConfig(max_ik_checks=5))
    assert plan.n_ranked > 0
    assert len(plan.J) == 0 and plan.q_grasp is not None and plan.q_grasp.shape == (0, 7)
    assert plan.n_ik_checked == plan.n_unreachable == 5


def test_chosen_grasps_come_with_their_joint_configurations(scorer, kin):
    cloud = box_cloud((0.06, 0.04, 0.10))
    n = len(cloud.points)
    plan = plan_grasps(GraspQuery(cloud.points, cloud.normals, np.zeros(n, np.float32), np.zeros(n, bool),
                                  cloud.camera_position, table=TABLE), scorer=scorer, kin=kin,
                       config=PlannerConfig(top_k=4))
    assert plan.q_grasp.shape == plan.q_pregrasp.shape == (4, 7)
    for T, qg, qp in zip(plan.T_world_grasp, plan.q_grasp, plan.q_pregrasp, strict=True):
        assert np.allclose(kin.fk(qg)[:3, 3], T[:3, 3], atol=1e-3)
        assert np.allclose(kin.fk(qp)[:3, 3], T[:3, 3] - 0.10 * T[:3, 2], atol=1e-3)
        assert kin.within_limits(qg) and kin.within_limits(qp)
