"""Pure geometry of the perception stage, on known answers."""

from __future__ import annotations

import numpy as np
import pytest

from database.render import look_at
from services.perception.cloud import (
    downsample_indices,
    estimate_normals,
    plane_to_world,
    principal_axes,
    resting_axes,
)
from shared.scene import transform_points


def test_plane_to_world_of_the_table_seen_by_a_camera():
    T = look_at(np.array([0.5, 0.2, 0.6]), np.zeros(3))
    rng = np.random.default_rng(1)
    world = np.c_[rng.uniform(-0.3, 0.3, (50, 2)), np.zeros(50)]  # on z = 0
    camera = transform_points(np.linalg.inv(T), world)
    n = np.linalg.svd(camera - camera.mean(0))[2][2]
    d = -n @ camera.mean(0)
    plane_world = plane_to_world(np.append(n, d), T)
    np.testing.assert_allclose(np.abs(plane_world), [0, 0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(transform_points(T, camera), world, atol=1e-12)


def test_downsample_is_bounded_unique_and_spread():
    rng = np.random.default_rng(0)
    # a dense patch and a sparse one: voxel selection keeps the sparse patch, not a random 1 %
    dense = np.c_[rng.uniform(0, 0.1, (40_000, 2)), np.zeros(40_000)]
    sparse = np.c_[rng.uniform(0.2, 0.3, (400, 2)), np.zeros(400)]
    points = np.concatenate([dense, sparse]).astype(np.float32)
    keep = downsample_indices(points, 3000)
    assert 2700 <= len(keep) <= 3000
    assert len(np.unique(keep)) == len(keep)
    assert (keep >= 40_000).sum() > 150  # most of the sparse patch survives
    assert len(downsample_indices(points[:100], 3000)) == 100


@pytest.mark.parametrize("max_points", [64, 500, 5000])
def test_downsample_respects_any_bound(max_points):
    points = np.random.default_rng(2).normal(size=(20_000, 3)).astype(np.float32)
    assert len(downsample_indices(points, max_points)) <= max_points


def test_normals_of_a_plane_face_the_viewpoint():
    rng = np.random.default_rng(3)
    plane = np.c_[rng.uniform(-0.1, 0.1, (500, 2)), np.zeros(500)]
    up = estimate_normals(plane, np.array([0.0, 0.0, 1.0]))
    down = estimate_normals(plane, np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(up, np.tile([0, 0, 1], (500, 1)), atol=1e-6)
    np.testing.assert_allclose(down, -up, atol=1e-6)


def test_principal_axes_of_a_rod():
    rng = np.random.default_rng(4)
    direction = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    points = np.outer(rng.uniform(-0.2, 0.2, 2000), direction) + rng.normal(0, 0.005, (2000, 3)) + [1, 2, 3]
    centroid, axes, variances = principal_axes(points)
    np.testing.assert_allclose(centroid, [1, 2, 3], atol=0.01)
    assert abs(axes[0] @ direction) > 0.999
    assert axes[0][np.argmax(np.abs(axes[0]))] > 0  # sign convention
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(axes) > 0 and variances[0] > variances[1] >= variances[2]


def _mug_like(rng: np.random.Generator) -> np.ndarray:
    """An upright 8 cm cylinder 9 cm tall on z = 0 at (0.5, 0), its handle a 3 x 1.5 x 5 cm block on
    its +y side; only the camera's half (x < 0.5) and the top are seen."""
    phi = rng.uniform(np.pi / 2, 3 * np.pi / 2, 3000)
    z = rng.uniform(0.0, 0.09, 3000)
    wall = np.c_[0.5 + 0.04 * np.cos(phi), 0.04 * np.sin(phi), z]
    rim = np.c_[0.5 + 0.04 * np.cos(p := rng.uniform(0, 2 * np.pi, 500)), 0.04 * np.sin(p), np.full(500, 0.09)]
    handle = np.c_[rng.uniform(0.49, 0.505, 600), rng.uniform(0.04, 0.07, 600), rng.uniform(0.02, 0.07, 600)]
    return np.vstack([wall, rim, handle])


def test_resting_axes_follow_the_footprint_of_a_low_object():
    rng = np.random.default_rng(5)
    points = _mug_like(rng)
    centroid, axes, variances = resting_axes(points, np.array([0.0, 0.0, 1.0]), 0.0)
    assert abs(axes[0] @ [0.0, 1.0, 0.0]) > 0.95  # through body and handle, in the table plane
    assert abs(axes[0][2]) < 1e-9 and np.allclose(np.abs(axes[2]), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(axes) > 0 and axes[0][np.argmax(np.abs(axes[0]))] > 0
    np.testing.assert_allclose(centroid, points.mean(axis=0))
    assert variances.shape == (3,)


def test_resting_axes_of_a_tall_object_run_up_from_the_table():
    rng = np.random.default_rng(6)
    phi, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0.0, 0.25, 3000)
    bottle = np.c_[0.5 + 0.035 * np.cos(phi), 0.035 * np.sin(phi), z + 0.1]  # a table at z = 0.1
    _, axes, _ = resting_axes(bottle, np.array([0.0, 0.0, 1.0]), 0.1)
    np.testing.assert_allclose(axes[0], [0.0, 0.0, 1.0])
    assert abs(axes[1][2]) < 1e-9
