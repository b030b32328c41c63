"""Parts on the side of a standing body of revolution, on clouds of known shape."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.cloud import estimate_normals, resting_axes
from services.perception.regions import build_regions
from services.perception.side_parts import arc_of, fit_circle, side_parts

UP = np.array([0.0, 0.0, 1.0])


def _mug(rng: np.random.Generator, *, handle: bool = True, seen_deg: float = 360.0,
         holes: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A 4 cm radius, 9 cm tall wall around (0.5, 0.1) seen round ``seen_deg`` and a handle loop
    (3 cm out, in the x-z plane at +x) of 1 cm cross-section; ``holes`` drops the handle's outer
    upright (a depth hole). Returns the points and the handle's mask."""
    centre = np.array([0.5, 0.1, 0.0])
    a = rng.uniform(-np.radians(seen_deg) / 2, np.radians(seen_deg) / 2, 4000) + np.pi / 2
    wall = np.c_[0.04 * np.cos(a), 0.04 * np.sin(a), rng.uniform(0.0, 0.09, 4000)]
    parts = [wall + rng.normal(0, 0.001, wall.shape)]
    if handle:
        t = rng.uniform(0, np.pi, 500)  # a half-ellipse loop from the wall, 3 cm out, 2.5-7.5 cm up
        keep = ~((t > 1.0) & (t < 2.1)) if holes else np.ones(len(t), bool)
        loop = np.c_[0.038 + 0.03 * np.sin(t), rng.normal(0, 0.004, len(t)), 0.05 + 0.025 * np.cos(t)][keep]
        parts.append(loop)
    points = np.concatenate(parts) + centre
    is_handle = np.r_[np.zeros(len(parts[0]), bool), np.ones(len(points) - len(parts[0]), bool)]
    return points, is_handle


def test_circle_fit_on_an_arc_with_outliers():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, np.pi, 300)  # half a circle, as a camera sees a cylinder
    uv = np.c_[0.3 + 0.05 * np.cos(a), -0.2 + 0.05 * np.sin(a)]
    uv = np.concatenate([uv, rng.uniform(-0.1, 0.1, (40, 2)) + np.array([0.3, -0.2])])
    centre, radius = fit_circle(uv)
    np.testing.assert_allclose(centre, [0.3, -0.2], atol=2e-3)
    assert radius == pytest.approx(0.05, abs=2e-3)


def test_arc_of_wraps_round_and_ignores_strays():
    start, span = arc_of(np.radians(np.r_[np.linspace(350, 370, 50), 180.0]))
    assert np.degrees(span) == pytest.approx(16, abs=1.0) and np.degrees(start) == pytest.approx(352, abs=1.0)


@pytest.mark.parametrize(("seen_deg", "holes"), [(360.0, False), (200.0, False), (360.0, True)])
def test_a_mugs_handle_is_found_whole(seen_deg, holes):
    points, is_handle = _mug(np.random.default_rng(2), seen_deg=seen_deg, holes=holes)
    body = side_parts(points, UP, 0.0)
    assert body.applies and body.radius_m == pytest.approx(0.04, abs=3e-3)
    assert len(body.side_parts) == 1  # a handle seen through a depth hole is still one part
    found = np.zeros(len(points), bool)
    found[body.side_parts[0]] = True
    iou = (found & is_handle).sum() / (found | is_handle).sum()
    assert iou > 0.7, iou


def test_no_side_part_on_a_plain_cup_or_a_lying_tool():
    rng = np.random.default_rng(3)
    cup, _ = _mug(rng, handle=False)
    assert side_parts(cup, UP, 0.0).side_parts == []
    # a hammer lying on the table: its footprint is no circle, so the model does not apply
    handle = np.c_[rng.uniform(-0.15, 0.15, 3000), rng.uniform(-0.012, 0.012, 3000), rng.uniform(0, 0.02, 3000)]
    head = np.c_[rng.uniform(0.13, 0.16, 800), rng.uniform(-0.05, 0.05, 800), rng.uniform(0, 0.03, 800)]
    body = side_parts(np.concatenate([handle, head]), UP, 0.0)
    assert not body.applies and body.side_parts == []


def test_the_handle_becomes_a_side_region_after_the_slabs():
    points, is_handle = _mug(np.random.default_rng(4))
    sides = side_parts(points, UP, 0.0).side_parts
    centroid, axes, _ = resting_axes(points, UP, 0.0, upright=True)
    np.testing.assert_allclose(axes[0], UP)
    normals = estimate_normals(points.astype(np.float32), np.array([0.0, -0.5, 0.5]))
    cut = build_regions(points, normals, np.zeros((len(points), 3)), centroid, axes, 5, sides)
    assert [r.side for r in cut.regions] == [False] * 5 + [True] and cut.slabs[-1] == -1
    handle = cut.regions[-1]
    assert is_handle[handle.point_indices].mean() > 0.9
    assert "on the side of the body" in handle.description
    slab_points = np.concatenate([r.point_indices for r in cut.regions[:5]])
    assert len(np.intersect1d(slab_points, handle.point_indices)) == 0  # the slabs hold the rest
    assert len(slab_points) + len(handle.point_indices) == len(points)
