"""The held area grown along the part into the next slab, on tools of known shape: the held part
goes on as far as its cross-section does, and no farther than a slab."""

from __future__ import annotations

import numpy as np

from shared.held_area import grow_along_part


def tool(sections: list[tuple[float, float, float, float]], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the top and sides of boxes lying along x, one per ``(x_start, x_end, width, height)``
    (m), 4 points per mm^2 of axis length; returns the points (N, 3) and each one's box index (N,)."""
    rng = np.random.default_rng(seed)
    pts, part = [], []
    for k, (x0, x1, w, h) in enumerate(sections):
        n = int((x1 - x0) * 4000 * (w + h) / 0.01)
        x = rng.uniform(x0, x1, n)
        s = rng.uniform(-1, 1, n)
        top = rng.random(n) < w / (w + h)
        y = np.where(top, s * w / 2, np.sign(s) * w / 2)
        z = np.where(top, h, rng.uniform(0, h, n))
        pts.append(np.stack([x, y, z], axis=1))
        part.append(np.full(n, k))
    return np.concatenate(pts), np.concatenate(part)


AXIS = np.array([1.0, 0.0, 0.0])


def test_a_handle_cut_inside_the_head_s_slab_is_grown_to_where_the_head_begins():
    # a wrench: handle 2 cm wide x 0.8 cm from x = -0.10 to 0.06, head 5 cm wide x 1.3 cm from 0.06 to 0.10;
    # slabs of 4 cm: the slab labelled head starts at 0.053 (7 mm of handle in it, unmarked)
    points, part = tool([(-0.10, 0.06, 0.02, 0.008), (0.06, 0.10, 0.05, 0.013)])
    held = points[:, 0] < 0.053
    grown = grow_along_part(points, AXIS, held, slab_m=0.04)
    assert points[(part == 0) & ~grown, 0].min(initial=0.06) > 0.058  # the handle, to within a 2 mm slice
    assert points[grown & (part == 1), 0].max(initial=0.06) < 0.062  # at most one 2 mm slice of the head
    assert np.array_equal(grow_along_part(points, -AXIS, held, slab_m=0.04), grown)  # the axis's sign does not matter


def test_the_growth_stops_where_the_cross_section_changes_either_way_and_after_one_slab():
    # a screwdriver held by its shaft (6 mm) cut 1 cm short of the 3 cm handle: stops at the handle
    points, part = tool([(-0.10, 0.0, 0.03, 0.03), (0.0, 0.12, 0.006, 0.006)])
    held = points[:, 0] > 0.01
    grown = grow_along_part(points, AXIS, held, slab_m=0.03)
    assert points[(part == 1) & ~grown, 0].max(initial=0.0) < 0.006  # the thin shaft's sparse slices
    assert points[grown & (part == 0), 0].min(initial=0.0) > -0.002
    # one uniform rod: the held area grows by one slab length and no more
    rod, _ = tool([(-0.10, 0.10, 0.015, 0.015)])
    grown = grow_along_part(rod, AXIS, rod[:, 0] < 0.0, slab_m=0.04)
    assert 0.035 < rod[grown, 0].max() <= 0.04 + 1e-9


def test_a_held_area_that_reaches_the_ends_or_is_empty_is_left_as_it_is():
    points, _ = tool([(-0.05, 0.05, 0.02, 0.01)])
    everything = np.ones(len(points), bool)
    assert grow_along_part(points, AXIS, everything, 0.02).all()
    assert not grow_along_part(points, AXIS, ~everything, 0.02).any()
    # the held end slab reaches the object's end at -0.05: only its other edge grows
    held = points[:, 0] < -0.03
    grown = grow_along_part(points, AXIS, held, slab_m=0.02)
    assert points[grown, 0].min() == points[held, 0].min() and points[grown, 0].max() > -0.015
