"""The analytic sampler on single-view clouds of a box and cylinders with known geometry."""

from __future__ import annotations

import numpy as np

from services.grasp_planner.antipodal import sample_grasps
from services.grasp_planner.cloud import ZBuffer, farthest_point_sampling, voxel_downsample
from services.grasp_planner.frames import SamplerConfig
from services.grasp_planner.gripper import FRANKA_HAND, box_corners, points_in_boxes
from services.grasp_planner.planning import PlannerConfig
from services.grasp_planner.synthetic import box_cloud, cylinder_cloud
from tests.grasp_planner.conftest import plan_without_human, scene_of


def test_box_is_grasped_across_its_narrow_side(scorer, kin):
    yaw = 0.4
    cloud = box_cloud((0.06, 0.04, 0.10), yaw_rad=yaw, noise_m=0.0005)
    plan = plan_without_human(cloud, scorer, kin, PlannerConfig(top_k=5))
    assert len(plan.J) == 5
    short_axis = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    closing = plan.T_world_grasp[:, :3, 1]
    assert np.all(np.abs(closing @ short_axis) > 0.95)
    assert np.all((plan.width_m > 0.055) & (plan.width_m < 0.065))  # 4 cm + 2 x 1 cm margin
    # the grasp centre lies inside the box
    local = (plan.T_world_grasp[:, :3, 3] - [0.5, 0.0, 0.05]) @ np.array(
        [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    assert np.all(np.abs(local) <= [0.03, 0.02 + 0.003, 0.05])


def test_cylinder_is_grasped_across_its_diameter(scorer, kin):
    cloud = cylinder_cloud(0.025, 0.12, noise_m=0.0005)
    plan = plan_without_human(cloud, scorer, kin, PlannerConfig(top_k=5))
    assert len(plan.J) == 5
    T = plan.T_world_grasp
    assert np.all(np.abs(T[:, 2, 1]) < 0.2)  # closing horizontal: across, not along the 12 cm axis
    # the closing line passes through the cylinder's axis
    o, y = T[:, :2, 3] - np.array([0.5, 0.0]), T[:, :2, 1] / np.linalg.norm(T[:, :2, 1], axis=1, keepdims=True)
    off_axis = np.abs(o[:, 0] * y[:, 1] - o[:, 1] * y[:, 0])
    assert np.all(off_axis < 0.005)
    assert np.all((plan.width_m > 0.064) & (plan.width_m <= 0.08))
    assert plan.full_antipodal[0]


def test_seven_cm_cylinder_gets_no_grasp():
    """7 cm across needs 9 cm of opening with the 1 cm margins; the Franka hand opens 8 cm."""
    result = sample_grasps(scene_of(cylinder_cloud(0.035, 0.12)))
    assert len(result.candidates) == 0
    assert result.n_rejected["width"] > 0
    assert sum(result.n_rejected.values()) == result.n_sampled


def test_counts_add_up_and_candidates_respect_table_and_approach():
    table_z = 0.2
    cloud = box_cloud((0.06, 0.04, 0.10), table_z_m=table_z)
    result = sample_grasps(scene_of(cloud, table=(np.array([0.0, 0.0, 1.0]), table_z)), max_candidates=1500)
    c = result.candidates
    config = SamplerConfig()
    # edges + four top-down yaws per approach point (more where several depths fit) + the rim samples
    assert result.n_sampled >= 1500 + config.top_down_yaws * config.n_approach + config.n_rim
    assert sum(result.n_rejected.values()) + len(c) == result.n_sampled
    assert result.n_rejected["table"] > 0
    boxes = FRANKA_HAND.boxes(c.width_m)
    corners = box_corners(boxes).reshape(len(c), -1, 3) @ c.T_world_grasp[:, :3, :3].transpose(0, 2, 1)
    corners += c.T_world_grasp[:, None, :3, 3]
    assert np.all(corners[..., 2] >= table_z + 0.005 - 1e-9)
    assert np.all(c.T_world_grasp[:, 2, 2] < 0.1)  # never from below
    # the frames are rotations: x = y cross z
    R = c.T_world_grasp[:, :3, :3]
    assert np.allclose(np.cross(R[:, :, 1], R[:, :, 2]), R[:, :, 0], atol=1e-6)


def test_observed_obstacles_block_the_fingers():
    cloud = box_cloud((0.06, 0.04, 0.10))
    free = sample_grasps(scene_of(cloud))
    # a wall of observed points 15 mm beside the box's +y face, as tall as the box
    gy, gz = np.meshgrid(np.linspace(0.42, 0.58, 40), np.linspace(0.0, 0.12, 30))
    wall = np.stack([gy.ravel(), np.full(gy.size, 0.035), gz.ravel()], axis=1)
    blocked = sample_grasps(scene_of(cloud, obstacles=wall))
    assert blocked.n_rejected["collision"] > free.n_rejected["collision"]
    c = blocked.candidates
    assert len(c) > 0
    seen, _ = voxel_downsample(wall, 0.004)  # what the sampler checks
    local = (seen[None] - c.T_world_grasp[:, None, :3, 3]) @ c.T_world_grasp[:, :3, :3]
    boxes = FRANKA_HAND.boxes(c.width_m)
    assert not any(points_in_boxes(local, boxes[:, b]).any() for b in range(3))


def test_zbuffer_occlusion():
    gx, gy = np.meshgrid(np.linspace(-0.1, 0.1, 50), np.linspace(-0.1, 0.1, 50))
    plane = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    zbuf = ZBuffer.build(plane, np.array([0.0, 0.0, 1.0]))
    probe = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, -0.005], [0.0, 0.0, -0.05], [0.5, 0.5, -0.05]])
    assert zbuf.occluded(probe, 0.01).tolist() == [False, False, True, False]


def test_voxel_downsample_and_fps_known_answers():
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.011, 0.0, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    out, out_n = voxel_downsample(pts, 0.01, nrm)
    order = np.argsort(out[:, 0])
    assert np.allclose(out[order], [[0.002, 0.002, 0.002], [0.011, 0.0, 0.0]])
    assert np.allclose(out_n[order][0], [0.0, np.sqrt(0.5), np.sqrt(0.5)])
    line = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 0, 0], [0.9, 0, 0]])
    assert farthest_point_sampling(line, 3).tolist() == [0, 1, 2]
