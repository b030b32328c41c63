"""The planner on single views of real scanned tools (../shared/data, skipped when absent)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.grasp_planner.cloud import voxel_downsample
from services.grasp_planner.gripper import FRANKA_HAND, points_in_boxes
from services.grasp_planner.planning import GraspQuery, PlannerConfig, plan_grasps
from tests.grasp_planner.conftest import TABLE

pytestmark = pytest.mark.data
CAMERA = np.array([0.0, -0.45, 0.55])


def placed_mesh(data, object_id: str, resting: bool = False):
    """The scan's vertices (V, 3) on the table centred at (0.5, 0) (as scanned, or ``resting`` in its
    stable pose), faces (F, 3), vertex part labels (V,), the manifest entry."""
    o3d = pytest.importorskip("open3d")
    entry = next(o for o in json.loads((data / "manifest.json").read_text())["objects"] if o["id"] == object_id)
    mesh = o3d.io.read_triangle_mesh(str(data / entry["mesh"]))
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if resting:
        from database.shapes.mesh import resting_pose

        T = resting_pose(V, F)
        V = V @ T[:3, :3].T + T[:3, 3]
    V = V - [*V[:, :2].mean(axis=0), V[:, 2].min()] + [0.5, 0.0, 0.0]
    return V, F, np.load(data / entry["labels"]), entry


def single_view(data, object_id: str, n_points: int = 3000, camera: np.ndarray = CAMERA, resting: bool = False):
    """Ray-cast the mesh lying on the table at (0.5, 0) from ``camera``: points, normals toward the
    camera, and whether each point lies on the part a person grasps."""
    o3d = pytest.importorskip("open3d")
    V, F, labels, entry = placed_mesh(data, object_id, resting)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    rays = scene.create_rays_pinhole(fov_deg=35, center=[0.5, 0.0, 0.05], eye=np.asarray(camera).tolist(),
                                     up=[0, 0, 1], width_px=640, height_px=480)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().ravel()
    r = rays.numpy().reshape(-1, 6)
    ok = np.isfinite(t)
    points = r[ok, :3] + t[ok, None] * r[ok, 3:]
    normals = hit["primitive_normals"].numpy().reshape(-1, 3)[ok]
    normals = np.where((np.sum((camera - points) * normals, axis=1) > 0)[:, None], normals, -normals)
    part = labels[F[hit["primitive_ids"].numpy().ravel()[ok], 0]]
    human = [int(k) for k, v in entry["parts"].items() if v == entry["human_grasp_part"]]
    keep = np.random.default_rng(0).choice(len(points), min(n_points, len(points)), replace=False)
    return points[keep].astype(np.float32), normals[keep].astype(np.float32), np.isin(part[keep], human)


@pytest.mark.parametrize("object_id", ["ycb_hammer", "ycb_phillips_screwdriver", "ycb_knife", "ycb_power_drill",
                                       "contactdb_mug", "contactdb_cup"])
def test_real_tools_get_collision_free_reachable_grasps(shared_data, scorer, kin, object_id):
    points, normals, human = single_view(shared_data, object_id)
    plan = plan_grasps(GraspQuery(points, normals, human.astype(np.float32), human, CAMERA, table=TABLE),
                       scorer=scorer, kin=kin, config=PlannerConfig(top_k=3))
    assert len(plan.J) >= 1
    assert np.all(plan.width_m <= FRANKA_HAND.max_width_m)
    seen, _ = voxel_downsample(points, 0.004)
    local = (seen[None] - plan.T_world_grasp[:, None, :3, 3]) @ plan.T_world_grasp[:, :3, :3]
    boxes = FRANKA_HAND.boxes(plan.width_m)
    assert not any(points_in_boxes(local, boxes[:, b]).any() for b in range(3))
    for T, q in zip(plan.T_world_grasp, plan.q_grasp, strict=True):
        assert np.allclose(kin.fk(q)[:3, 3], T[:3, 3], atol=1e-3)
    if object_id == "ycb_power_drill":  # the handle is the person's: the robot takes the body
        assert plan.s_heat[0] == 0.0
    if object_id in ("contactdb_mug", "contactdb_cup"):  # 8 cm bodies: only the rim fits the hand
        top = points[:, 2].max()
        assert np.all(plan.width_m < 0.045) and np.all(plan.T_world_grasp[:, 2, 3] > top - 0.04)


def surface_samples(V: np.ndarray, F: np.ndarray, labels: np.ndarray, n: int = 60_000) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples (n, 3) of the whole mesh, the unseen side too, and their part labels (n,)."""
    rng = np.random.default_rng(0)
    tri = V[F]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(F), n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], axis=1)
    return np.einsum("nk,nkd->nd", bary, tri[f]), labels[F[f, np.argmax(bary, axis=1)]]


@pytest.mark.parametrize("camera", [CAMERA, np.array([0.95, 0.35, 0.5])], ids=["front", "side"])
@pytest.mark.parametrize("object_id", ["ycb_adjustable_wrench", "ycb_spatula"])
def test_a_real_wrench_or_spatula_lying_flat_is_held_off_its_handle_or_the_plan_says_it_cannot(
        shared_data, scorer, kin, object_id, camera):
    """Lying in its stable pose, seen from two sides: the chosen grasp holds the head or blade and no
    sample of the handle (the unseen side counted), or the plan is not task compliant."""
    points, normals, human = single_view(shared_data, object_id, camera=camera, resting=True)
    plan = plan_grasps(GraspQuery(points, normals, human.astype(np.float32), human, camera, table=TABLE),
                       scorer=scorer, kin=kin, config=PlannerConfig(top_k=3))
    assert len(plan.J) >= 1
    if not plan.task_compliant:
        assert plan.human_overlap[0] > 0
        return
    V, F, labels, entry = placed_mesh(shared_data, object_id, resting=True)
    samples, part = surface_samples(V, F, labels)
    handle = np.isin(part, [int(k) for k, v in entry["parts"].items() if v == entry["human_grasp_part"]])
    inside = FRANKA_HAND.closing_region(samples, plan.T_world_grasp[0], float(plan.width_m[0]))
    assert (inside & ~handle).sum() >= 10 and not (inside & handle).any()
