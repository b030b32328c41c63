"""The ray-cast scene renderer: geometry of depth, masks and part labels against the meshes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from database.render import Camera, SensorNoise, Table, look_at, place_on_table, render, sample_camera_pose
from shared.scene import check_rigid, transform_points
from tests.database.meshes import mesh_of

o3d = pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def objects():
    meshes = [mesh_of("spoon"), mesh_of("screwdriver")]
    return place_on_table(meshes, np.random.default_rng(1))


@pytest.fixture(scope="module")
def pose():
    return sample_camera_pose(np.random.default_rng(2), np.array([0.55, 0.0, 0.02]), distance_m=(0.45, 0.5))


def _world_vertices(obj):
    return transform_points(obj.T_world_object, obj.mesh.vertices)


def _distance_to_mesh(obj, points):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(_world_vertices(obj).astype(np.float32)),
                        o3d.core.Tensor(obj.mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_objects_rest_on_the_table(objects):
    for obj in objects:
        z = _world_vertices(obj)[:, 2]
        assert abs(z.min() - Table().height_m) < 1e-9


def test_camera_pose_is_plausible(pose):
    check_rigid(pose)
    target = np.array([0.55, 0.0, 0.02])
    assert 0.4 <= np.linalg.norm(pose[:3, 3] - target) <= 0.56
    assert pose[2, 2] < -0.5  # optical axis points down at the table
    assert pose[0, 3] < target[0]  # seen from the robot's side


def test_look_at_centres_the_target():
    T = look_at(np.array([0.2, 0.1, 0.6]), np.array([0.5, 0.0, 0.0]))
    cam = transform_points(np.linalg.inv(T), np.array([[0.5, 0.0, 0.0]]))
    np.testing.assert_allclose(cam[0, :2], 0.0, atol=1e-12)
    assert cam[0, 2] > 0


def test_exact_depth_lands_on_the_surfaces(objects, pose):
    scene = render(objects, pose, noise=None)
    assert scene.valid_depth().all()  # the table fills the view
    for k, obj in enumerate(objects, start=1):
        sel = scene.instance_ids == k
        assert sel.sum() > 200
        pts = scene.points_world(sel)
        assert np.percentile(_distance_to_mesh(obj, pts), 99) < 2e-4
    table = scene.points_world(scene.instance_ids == 0)
    np.testing.assert_allclose(table[:, 2], Table().height_m, atol=2e-4)


def test_mask_and_part_labels_agree_with_ray_hits(objects, pose):
    scene = render(objects, pose, noise=None)
    np.testing.assert_array_equal(scene.mask, scene.instance_ids == 1)
    assert np.all((scene.part_ids >= 0) == (scene.instance_ids > 0))
    trees = [cKDTree(_world_vertices(o)) for o in objects]
    for k, obj in enumerate(objects, start=1):
        sel = scene.instance_ids == k
        pts = scene.points_world(sel)
        # the hit lies on this object, not on the other one
        dists = np.stack([t.query(pts)[0] for t in trees])
        assert np.mean(np.argmin(dists, axis=0) == k - 1) > 0.99
        nearest = trees[k - 1].query(pts)[1]
        agree = obj.mesh.part_labels[nearest] == scene.part_ids[sel]
        assert agree.mean() > 0.97, agree.mean()
        assert set(np.unique(scene.part_ids[sel])) == set(range(len(obj.mesh.part_names)))


def test_sensor_effects(objects, pose):
    noise = SensorNoise()
    exact = render(objects, pose, noise=None)
    noisy = render(objects, pose, noise=noise, seed=5)
    np.testing.assert_array_equal(noisy.instance_ids, exact.instance_ids)  # ground truth stays exact
    valid = noisy.valid_depth()
    assert 0.001 < 1 - valid.mean() < 0.2
    err = (noisy.depth - exact.depth)[valid]
    sigma = noise.sigma_m(exact.depth[valid])
    assert 0.5 < np.std(err / sigma) < 1.5  # noise grows with depth as modelled
    assert np.all(np.abs(err) < 6 * sigma + noise.quantum_m)
    # dropouts gather at object edges
    edge = np.zeros_like(valid)
    inst = exact.instance_ids
    edge[1:-1, 1:-1] = (inst[1:-1, 1:-1] != inst[:-2, 1:-1]) | (inst[1:-1, 1:-1] != inst[2:, 1:-1])
    assert 1 - valid[edge].mean() > 5 * (1 - valid[~edge].mean())
    # back-projected noisy depth still lies on the surface within the noise
    for k, obj in enumerate(objects, start=1):
        sel = valid & (noisy.instance_ids == k)
        d = _distance_to_mesh(obj, noisy.points_world(sel))
        assert np.percentile(d, 95) < 4 * noise.sigma_m(0.5) + noise.quantum_m


def test_render_is_deterministic(objects, pose):
    a = render(objects, pose, seed=3)
    b = render(objects, pose, seed=3)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert a.K.tolist() == Camera().K.tolist()
