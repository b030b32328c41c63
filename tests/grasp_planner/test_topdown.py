"""Top-down candidates on thin parts lying flat: known geometry, its pure pieces, the bundled scenes."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.antipodal import sample_grasps
from services.grasp_planner.cloud import farthest_point_sampling
from services.grasp_planner.frames import FrameCandidates, SamplerConfig
from services.grasp_planner.gripper import FRANKA_HAND, box_corners
from services.grasp_planner.planning import GraspQuery, PlannerConfig, plan_grasps
from services.grasp_planner.synthetic import PartialCloud, box_cloud, cylinder_cloud, rod_cloud
from services.grasp_planner.topdown import (
    local_axis_angles,
    outline_in_friction_cones,
    plane_basis,
    top_down_candidates,
    unseen_extent_m,
)
from tests.grasp_planner.conftest import plan_without_human, scene_of

CONFIG = SamplerConfig()
#: the widest turn from the perpendicular that the pads' friction cones allow (mu = 0.5)
MAX_SIN = np.sin(np.arctan(CONFIG.mu))
YAWS = [0.0, 0.8, 1.6, 2.4]


def top_down_of(cloud) -> FrameCandidates:
    """The top-down generator alone on a synthetic cloud (table z = 0), at 48 FPS approach points."""
    points = cloud.points.astype(float)
    approach = farthest_point_sampling(points, CONFIG.n_approach)
    return top_down_candidates(points, cloud.normals.astype(float), approach, np.array([0.0, 0.0, 1.0]), 0.0,
                               cloud.camera_position, FRANKA_HAND, CONFIG)


def poses(c: FrameCandidates) -> np.ndarray:
    T = np.tile(np.eye(4), (len(c.rot), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = c.rot, c.centre
    return T


def check_across_from_above(T: np.ndarray, yaw: float, centre_xy: np.ndarray) -> None:
    """Grasps ``T`` (E, 4, 4) on a part along ``yaw`` through ``centre_xy`` lying on the table z = 0."""
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    assert np.allclose(T[:, :3, 2], [0.0, 0.0, -1.0])
    assert np.all(np.abs(T[:, :3, 1] @ axis) < MAX_SIN)  # across the part, within the friction cone
    # the closing line crosses the part's axis between the pads
    off = (T[:, :2, 3] - centre_xy) @ np.array([-axis[1], axis[0]])
    assert np.all(np.abs(off) < 0.01)
    # the fingertips come down to the tip clearance above the table, no lower
    tips = T[:, 2, 3] - FRANKA_HAND.tip_z_m
    assert np.allclose(tips, CONFIG.tip_clearance_m, atol=1e-6)


@pytest.mark.parametrize("yaw", YAWS)
def test_thin_rod_on_the_table_is_taken_from_above_across_it(scorer, kin, yaw):
    cloud = rod_cloud(0.003, 0.15, yaw_rad=yaw, noise_m=0.0003)
    c = top_down_of(cloud)
    assert len(c.width_m) >= 20
    check_across_from_above(poses(c), yaw, np.array([0.5, 0.0]))
    # 6 mm + 2 x 1 cm margin, plus at most the few mm the rod may run on unseen behind its far edge
    assert np.all((c.width_m > 0.026) & (c.width_m < 0.034))
    assert c.n_width + c.n_grip + len(c.width_m) == c.n_sampled
    plan = plan_without_human(cloud, scorer, kin, PlannerConfig(top_k=3))
    assert len(plan.J) == 3
    check_across_from_above(plan.T_world_grasp, yaw, np.array([0.5, 0.0]))
    # half antipodal (the sides are not seen), and the 6 mm rod rises 5 mm up the pads: a smaller contact
    assert not plan.full_antipodal.any() and np.all((plan.q > 0.25) & (plan.q < 0.4))


@pytest.mark.parametrize("yaw", YAWS)
def test_flat_blade_on_the_table_is_taken_from_above_across_it(scorer, kin, yaw):
    cloud = box_cloud((0.15, 0.02, 0.002), yaw_rad=yaw, noise_m=0.0003)
    plan = plan_without_human(cloud, scorer, kin, PlannerConfig(top_k=3))
    assert len(plan.J) == 3
    check_across_from_above(plan.T_world_grasp, yaw, np.array([0.5, 0.0]))
    assert np.all((plan.width_m > 0.039) & (plan.width_m < 0.050))  # 2 cm (a little more when turned) + margins
    # the hand keeps the tip clearance at every corner, at the commanded opening
    corners = box_corners(FRANKA_HAND.boxes(plan.width_m)).reshape(len(plan.J), -1, 3)
    world = corners @ plan.T_world_grasp[:, :3, :3].transpose(0, 2, 1) + plan.T_world_grasp[:, None, :3, 3]
    assert np.all(world[..., 2] >= CONFIG.tip_clearance_m - 1e-9)


def test_plate_wider_than_the_hand_gets_no_grasp():
    """7 cm across needs 9 cm with the margins: no top-down grasp is made up on a wide flat plate."""
    for yaw in (0.0, 0.7):
        result = sample_grasps(scene_of(box_cloud((0.15, 0.07, 0.002), yaw_rad=yaw)))
        assert len(result.candidates) == 0
        assert sum(result.n_rejected.values()) == result.n_sampled


def test_the_unseen_back_of_a_tall_box_keeps_top_down_grasps_shallow():
    """A 6 x 4 x 10 cm box seen from 45 degrees: 4 cm down its far sides may run on unseen by more
    than the hand has left, so a top-down grasp takes only its top (the fingertips 1.5 or 2.5 cm
    down, across the 4 cm side); 2 cm tall, it is taken across the 4 cm side, opened for the unseen
    part: widest with the fingertips at the table, less so in a shallow pinch."""
    tall = top_down_of(box_cloud((0.06, 0.04, 0.10)))
    assert len(tall.width_m) > 0
    tips = tall.centre[:, 2] - FRANKA_HAND.tip_z_m
    assert np.all(tips >= 0.10 - 0.025 - 1e-6)  # never 4 cm down
    assert np.all(np.abs(tall.rot[:, 1, 1]) > 0.85) and np.all(tall.width_m <= FRANKA_HAND.max_width_m)
    low = top_down_of(box_cloud((0.06, 0.04, 0.02)))
    assert len(low.width_m) > 0
    assert np.all(np.abs(low.rot[:, 1, 1]) > 0.85)  # closing along y, across the 4 cm side (~ friction cone)
    assert np.all((low.width_m > 0.06) & (low.width_m <= FRANKA_HAND.max_width_m))
    # down to the table the far side's shadow is longest; a shallow pinch needs less of the opening
    tips = low.centre[:, 2] - FRANKA_HAND.tip_z_m
    deep, shallow = tips < 0.002, tips > 0.01
    assert deep.any() and shallow.any()
    assert np.all(low.width_m[deep] > 0.07) and np.median(low.width_m[shallow]) < np.median(low.width_m[deep]) - 0.005
    assert np.allclose(low.grip_m[shallow], 0.02 - tips[shallow], atol=0.002)


def test_a_bottle_cap_is_taken_only_as_deep_as_the_cap():
    """A 7 cm bottle body with a 2.8 cm cap of 2 cm on top: 4 or 2.5 cm down the pads would close on
    the shoulder, too wide; 1.5 cm down they hold the cap alone (or, shallower, its top)."""
    body = cylinder_cloud(0.035, 0.12, table_z_m=0.0)
    cap = cylinder_cloud(0.014, 0.02, table_z_m=0.12, seed=1)
    below_cap = ~((np.linalg.norm(body.points[:, :2] - [0.5, 0.0], axis=1) < 0.015) & (body.points[:, 2] > 0.119))
    cloud = PartialCloud(np.vstack([body.points[below_cap], cap.points]),
                         np.vstack([body.normals[below_cap], cap.normals]), body.camera_position)
    td = top_down_of(cloud)
    on_cap = np.linalg.norm(td.centre[:, :2] - [0.5, 0.0], axis=1) < 0.01
    assert on_cap.any()
    tips = td.centre[on_cap, 2] - FRANKA_HAND.tip_z_m
    assert np.all(tips >= 0.12) and np.any(np.abs(tips - (0.14 - 0.015)) < 0.003)  # above the shoulder at 12 cm
    assert np.allclose(td.grip_m[on_cap], 0.14 - tips, atol=0.003)
    assert np.all((td.width_m[on_cap] > 0.028) & (td.width_m[on_cap] <= FRANKA_HAND.max_width_m))


def test_pure_pieces_known_answers():
    basis = plane_basis(np.array([0.0, 0.0, 1.0]))
    assert np.allclose(basis @ basis.T, np.eye(2)) and np.allclose(basis[:, 2], 0.0)
    t = np.linspace(-0.05, 0.05, 101)
    line = np.stack([t * np.cos(0.3), t * np.sin(0.3)], axis=1)
    assert np.isclose(np.mod(local_axis_angles(line, line[[50]], 0.03)[0], np.pi), 0.3)
    # a camera 1 m above the origin; an edge 1 cm high at x = 0.5 shades 0.5 * 0.01 / 0.99 beyond it
    edge = np.array([[0.5, 0.0, 0.0]])
    args = (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), np.array([0.01]), np.array([0.0]))
    assert np.allclose(unseen_extent_m(edge, np.array([[1.0, 0.0, 0.0]]), *args), 0.5 * 0.01 / 0.99)
    assert np.allclose(unseen_extent_m(edge, np.array([[-1.0, 0.0, 0.0]]), *args), 0.0)  # the near side hides nothing
    # outlines under the pads: straight (ok), turned by 0.7 > mu (no), under a quarter of the pad (no)
    x = np.tile(np.linspace(-0.01, 0.01, 9), 2)
    straight = np.r_[np.full(9, 0.01), np.full(9, -0.01)]
    turned = straight + np.r_[0.7 * x[:9], np.zeros(9)]
    e = np.repeat([0, 1], 18)
    ok = outline_in_friction_cones(e, np.r_[x, x], np.r_[straight, turned], 2, FRANKA_HAND.finger_breadth_m, 0.5)
    assert ok.tolist() == [True, False]
    tip = np.abs(x) < 0.002
    assert not outline_in_friction_cones(np.zeros(int(tip.sum()), int), x[tip], straight[tip], 1,
                                          FRANKA_HAND.finger_breadth_m, 0.5)[0]


# ---- bundled scenes: the perception stage's own cloud, ground-truth parts ----

#: (scene, target, part names) of the thin tools lying flat
THIN_SCENES = ["spoon_table", "knife_and_mug", "screwdriver_table"]


@pytest.fixture(scope="module")
def perceived():
    """Scene name -> (points, normals, camera, table, part id per point or -1) as the perception stage
    delivers them (depth segmenter, 3000 points), with the scene's ground-truth parts."""
    from database.scenes import bundled_scene
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.scene import load_scene, scene_to_frame
    from shared.wire.perception import SegmentRequest

    settings = PerceptionSettings()
    segmenter = create("depth", settings)
    out = {}
    for name in THIN_SCENES:
        path, target, task = bundled_scene(name)
        scene = load_scene(path)
        reply = segment_frame(scene_to_frame(scene), SegmentRequest(object_name=target, task_text=task,
                                                                    max_points=3000), segmenter, settings)
        index = next(k for k, o in enumerate(scene.objects) if o.object_class == target)
        pix = np.asarray(reply.pixel_index)
        on_target = scene.instance_ids.reshape(-1)[pix] == index + 1
        part = np.where(on_target, scene.part_ids.reshape(-1)[pix], -1)
        plane = np.asarray(reply.table_plane_world, dtype=float)
        out[name] = (np.asarray(reply.points_world), np.asarray(reply.normals_world),
                     np.asarray(reply.camera_position_world), (plane[:3], float(-plane[3])), part,
                     scene.objects[index].part_names)
    return out


@pytest.mark.parametrize("name", THIN_SCENES)
def test_every_part_of_a_thin_tool_gets_a_grasp_that_avoids_the_other(perceived, scorer, kin, name):
    """Whichever part the person holds, the best reachable grasp holds the other one and none of it."""
    points, normals, camera, table, part, part_names = perceived[name]
    for person in range(len(part_names)):
        area = part == person
        plan = plan_grasps(GraspQuery(points, normals, area.astype(np.float32), area, camera, table=table),
                           scorer=scorer, kin=kin, config=PlannerConfig(top_k=1))
        assert len(plan.J) == 1, f"{name}: no grasp when the person holds the {part_names[person]}"
        held = part[FRANKA_HAND.closing_region(points, plan.T_world_grasp[0], plan.width_m[0])]
        assert plan.s_heat[0] == 0.0
        assert (held >= 0).any() and not (held == person).any(), (name, part_names[person], held)
        assert plan.q_grasp is not None and np.allclose(kin.fk(plan.q_grasp[0])[:3, 3],
                                                        plan.T_world_grasp[0, :3, 3], atol=1e-3)
