"""Regions along the principal axis, crops and PNG encoding."""

from __future__ import annotations

import io

import matplotlib.image as mpimg
import numpy as np
import pytest

from services.perception.cloud import estimate_normals, principal_axes
from services.perception.crops import crop_box, encode_png, region_crop
from services.perception.regions import assign_regions, build_regions, region_edges


def _hammer_like(rng: np.random.Generator) -> np.ndarray:
    """A 0.30 m handle along x (thin) with a wide head at x = +0.15."""
    handle = np.c_[rng.uniform(-0.15, 0.15, 3000), rng.uniform(-0.012, 0.012, 3000), np.zeros(3000)]
    head = np.c_[rng.uniform(0.13, 0.16, 800), rng.uniform(-0.05, 0.05, 800), np.zeros(800)]
    return np.concatenate([handle, head])


def test_edges_and_assignment_cover_the_ends():
    axial = np.array([-1.0, -0.5, 0.0, 0.49, 1.0])
    edges = region_edges(axial, 4, trim=0.0)
    np.testing.assert_allclose(edges, [-1, -0.5, 0, 0.5, 1])
    np.testing.assert_array_equal(assign_regions(axial, edges), [0, 1, 2, 2, 3])


def test_a_few_stray_points_do_not_stretch_the_end_slab():
    # 1,000 points over [0, 0.1] m and 3 stray table points 5 cm beyond: the slabs span the object
    axial = np.r_[np.linspace(0.0, 0.1, 1000), [0.14, 0.145, 0.15]]
    edges = region_edges(axial, 5)
    assert edges[0] == pytest.approx(0.0, abs=1e-3) and edges[-1] == pytest.approx(0.1, abs=1e-3)
    assert assign_regions(axial, edges)[-3:].tolist() == [4, 4, 4]  # beyond the edge: the end slab


def test_regions_ordered_along_the_axis_with_sensible_geometry():
    rng = np.random.default_rng(0)
    points = _hammer_like(rng)
    normals = estimate_normals(points, np.array([0.0, 0.0, 1.0]))
    colours = np.full((len(points), 3), [0.8, 0.2, 0.1])
    centroid, axes, _ = principal_axes(points)
    cut = build_regions(points, normals, colours, centroid, axes, 5)
    regions = cut.regions
    assert [r.index for r in regions] == list(range(5)) and cut.slabs == list(range(5))
    along = [float((r.centre_world - centroid) @ axes[0]) for r in regions]
    assert along == sorted(along)
    assert all(r.axial_start_m < r.axial_end_m for r in regions)
    assert abs(sum(r.point_fraction for r in regions) - 1) < 1e-9
    np.testing.assert_array_equal(np.sort(np.concatenate([r.point_indices for r in regions])), np.arange(len(points)))
    # the head end is the widest region, the handle regions are narrow
    head = regions[-1] if axes[0][0] > 0 else regions[0]
    assert head.width_m > 0.08 and min(r.width_m for r in regions) < 0.03
    assert "red" in head.description and "flat surface" in head.description
    assert regions[0].description.startswith("region 1 of 5 (one end")


def test_empty_slabs_are_left_out():
    rng = np.random.default_rng(1)
    # two blobs along x with a gap in the middle
    points = np.concatenate([np.c_[rng.uniform(-0.2, -0.1, 500), rng.normal(0, 0.01, (500, 2))],
                             np.c_[rng.uniform(0.1, 0.2, 500), rng.normal(0, 0.01, (500, 2))]])
    centroid, axes, _ = principal_axes(points)
    cut = build_regions(points, estimate_normals(points, np.array([0, 0, 1.0])), np.zeros((1000, 3)),
                        centroid, axes, 5)
    assert cut.slabs == [0, 1, 3, 4]  # slab 2 (the gap) is empty
    assert [r.index for r in cut.regions] == [0, 1, 2, 3]


def test_png_round_trip():
    rgb = np.random.default_rng(2).integers(0, 256, (37, 53, 3), dtype=np.uint8)
    decoded = mpimg.imread(io.BytesIO(encode_png(rgb)), format="png")
    np.testing.assert_array_equal((decoded * 255).round().astype(np.uint8), rgb)


def test_crop_is_padded_clipped_and_dims_outside():
    rgb = np.full((100, 120, 3), 200, dtype=np.uint8)
    rows, cols = np.mgrid[40:50, 60:100]
    pixel_index = (rows * 120 + cols).ravel()
    assert crop_box(rows.ravel(), cols.ravel(), (100, 120)) == (50, 21, 110, 69)
    # 48 px centred on pixel 0, clipped at the border
    assert crop_box(np.array([0]), np.array([0]), (100, 120)) == (0, 0, 25, 25)
    crop = region_crop(rgb, pixel_index)
    assert crop.shape == (48, 60, 3)
    assert crop[24, 30, 0] == 200 and crop[0, 0, 0] == 80
