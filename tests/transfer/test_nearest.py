"""Open3D's KD-tree answers as scipy's; the nearest-vertex grid as a KD-tree within a cell, and its disk
cache round-trips."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from services.transfer.nearest import ExactNearest, NearestGrid, nearest_grid
from tests.transfer.test_alignment import mug


def test_the_exact_index_gives_scipys_answers_on_a_mug() -> None:
    points, _, _ = mug(np.random.default_rng(0))
    rng = np.random.default_rng(3)
    queries = np.vstack([points[rng.choice(len(points), 3000)] + rng.normal(scale=0.01, size=(3000, 3)),
                         rng.uniform(-1.0, 1.0, size=(200, 3))])
    d, idx = ExactNearest(points).query(queries)
    d_true, idx_true = cKDTree(points).query(queries)
    np.testing.assert_array_equal(idx, idx_true)
    np.testing.assert_allclose(d, d_true, rtol=1e-12, atol=1e-15)
    assert idx.dtype == np.int64


def test_isolated_points_are_found_exactly() -> None:
    corners = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]])
    grid = NearestGrid.build(corners)
    queries = corners + np.array([0.004, -0.003, 0.002])
    d, idx = grid.query(queries)
    np.testing.assert_array_equal(idx, [0, 1, 2, 3])
    np.testing.assert_allclose(d, np.full(4, np.sqrt(0.004**2 + 0.003**2 + 0.002**2)))


def test_the_grid_agrees_with_a_kd_tree_within_a_cell_on_a_mug() -> None:
    points, _, _ = mug(np.random.default_rng(0))
    grid = NearestGrid.build(points)
    rng = np.random.default_rng(1)
    near = points[rng.choice(len(points), 5000)] + rng.normal(scale=0.01, size=(5000, 3))  # ~1 cm off
    far = points.mean(axis=0) + rng.uniform(-0.3, 0.3, size=(500, 3))  # mostly past the grid
    for queries in (near, far):
        d, idx = grid.query(queries)
        d_true, idx_true = cKDTree(points).query(queries)
        np.testing.assert_allclose(d, np.linalg.norm(points[idx] - queries, axis=1))
        assert (d >= d_true - 1e-12).all()
    d, idx = grid.query(near)
    d_true, idx_true = cKDTree(points).query(near)
    assert (d - d_true).max() <= np.sqrt(3) * grid.cell_m
    assert np.mean(idx == idx_true) > 0.98
    assert (d - d_true).mean() < 0.01 * grid.cell_m


def test_the_cache_returns_the_grid_it_stored_and_rebuilds_an_unreadable_one(tmp_path, caplog) -> None:
    points = mug(np.random.default_rng(0))[0][::10]
    built = nearest_grid(points, tmp_path)
    (stored,) = tmp_path.glob("grid-*.npz")
    loaded = nearest_grid(points, tmp_path)
    np.testing.assert_array_equal(loaded.nearest, built.nearest)
    assert loaded.cell_m == built.cell_m and np.array_equal(loaded.origin_m, built.origin_m)
    stored.write_bytes(b"not a grid")
    rebuilt = nearest_grid(points, tmp_path)
    np.testing.assert_array_equal(rebuilt.nearest, built.nearest)
    assert "unreadable nearest grid" in caplog.text
    assert nearest_grid(points + 0.001, tmp_path) is not None and len(list(tmp_path.glob("grid-*.npz"))) == 2


@pytest.mark.parametrize("flat_axis", [0, 1, 2])
def test_a_flat_point_set_still_gets_a_grid(flat_axis: int) -> None:
    points = np.random.default_rng(2).uniform(size=(200, 3))
    points[:, flat_axis] = 0.0
    grid = NearestGrid.build(points, margin=0.0)
    assert grid.nearest.shape[flat_axis] == 2
    d, idx = grid.query(points)
    assert np.mean(idx == np.arange(200)) > 0.98 and (d <= np.sqrt(3) * grid.cell_m).all()
