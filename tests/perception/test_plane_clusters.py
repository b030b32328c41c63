"""Support plane, smoothing over pixels and voxel clustering, on known answers."""

from __future__ import annotations

import numpy as np

from services.perception.clusters import label_clusters
from services.perception.plane import fit_support_plane, robust_sigma, smooth_over_pixels
from services.perception.segmenters.depth import merge_stacked


def _grid(n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.3, 0.3, (n, 2))


def test_the_table_is_found_under_a_larger_wall():
    rng = np.random.default_rng(0)
    # camera frame: y down; the table is y = 0.4 (below the camera), the wall z = 1.0 (ahead)
    table = np.c_[_grid(20_000, rng)[:, 0], np.full(20_000, 0.4), 0.7 + _grid(20_000, rng)[:, 1]]
    wall = np.c_[_grid(40_000, rng), np.full(40_000, 1.0)]
    points = np.concatenate([table, wall]).astype(np.float32)
    points += rng.normal(0, 0.001, points.shape).astype(np.float32)
    up = np.array([0.0, -1.0, 0.0])
    found = fit_support_plane(points, up_camera=up)
    assert found is not None
    np.testing.assert_allclose(found.plane, [0, -1, 0, 0.4], atol=2e-3)  # unit normal toward the camera
    assert found.inliers[:20_000].mean() > 0.99 and found.inliers[20_000:].mean() < 0.05
    assert 0.0005 < found.noise_m < 0.002
    assert abs(found.heights(np.array([[0.0, 0.3, 0.7]]))[0] - 0.1) < 2e-3  # 10 cm above the table
    # without knowing up, the largest plane wins; with only a wall there is no table
    assert abs(fit_support_plane(points).plane[2]) > 0.99
    assert fit_support_plane(wall.astype(np.float32), up_camera=up) is None


def test_robust_sigma_ignores_outliers():
    values = np.random.default_rng(1).normal(0, 0.002, 10_000)
    values[:500] = 1.0
    assert abs(robust_sigma(values) - 0.002) < 2e-4


def test_smoothing_counts_only_pixels_with_values():
    shape = (3, 4)
    pixel_index = np.array([0, 1, 4, 11])  # (0,0) (0,1) (1,0) and the far corner (2,3)
    smoothed = smooth_over_pixels(np.array([1.0, 2.0, 3.0, 10.0], np.float32), pixel_index, shape)
    np.testing.assert_allclose(smoothed, [2.0, 2.0, 2.0, 10.0])


def test_clusters_split_at_gaps_merge_when_touching_and_drop_noise():
    rng = np.random.default_rng(2)
    a = rng.uniform(0, 0.05, (500, 3))
    b = rng.uniform(0, 0.05, (300, 3)) + np.array([0.17, 0, 0])  # 6 cm from c: apart
    c = rng.uniform(0, 0.05, (200, 3)) + np.array([0.052, 0, 0])  # 2 mm from a: touching
    lone = np.array([[0.5, 0.5, 0.5]])
    labels = label_clusters(np.concatenate([a, b, c, lone]), voxel_m=0.01, min_points=5)
    assert len(set(labels[:500])) == 1 and set(labels[:500]) == set(labels[800:1000])  # a + c
    assert labels[0] == 0 and set(labels[500:800]) == {1}  # the largest first
    assert labels[-1] == -1


def test_a_cluster_on_top_of_another_joins_it_but_neighbours_stay_apart():
    rng = np.random.default_rng(3)
    angle = rng.uniform(0, 2 * np.pi, 1500)
    radius = rng.uniform(0.02, 0.035, 1500)
    shoulders = np.c_[radius * np.cos(angle), radius * np.sin(angle), np.full(1500, 0.17)]  # a ring
    cap = np.c_[rng.uniform(-0.012, 0.012, (400, 2)), np.full(400, 0.22)]  # above its hole
    neighbour = np.c_[rng.uniform(0.08, 0.12, (300, 2)), np.full(300, 0.25)]  # taller, beside it
    points = np.concatenate([shoulders, cap, neighbour])
    labels = label_clusters(points, voxel_m=0.01, min_points=5)
    assert len(set(labels)) == 3  # apart in 3-D
    merged = merge_stacked(points, points[:, 2], labels, np.array([0.0, 0.0, 1.0]))
    assert len(set(merged[:1900])) == 1 and merged[0] == labels[0]
    assert set(merged[1900:]).isdisjoint(merged[:1900])
    # the same cap *below* the ring's height is another object, not a part of it
    low = points.copy()
    low[1500:1900, 2] = 0.05
    assert len(set(merge_stacked(low, low[:, 2], labels, np.array([0.0, 0.0, 1.0])))) == 3
