"""Rim candidates: the fingers straddle a thin wall at its free top edge (a pan's or a mug's rim,
a ladle's bowl).

A thin wall is seen from one side only and its top edge is a few millimetres wide, so the depth
image smooths the edge into the wall: no observed normal faces the palm there, and the edge
candidates of :mod:`.antipodal` (palm facing an approach point, closing along a contact normal at
right angles to it) find nothing. A person takes a pan by its rim by sliding the fingers down both
faces of the wall. Per wall point p (normal n at most ``rim_max_up`` along the table normal ``up``):

- **frame**: the hand closes through the wall (y = n, the +y pad on the seen face) and comes down
  along it (z = the downward direction in the wall's tangent plane, ``-up + (up · n) n``); and,
  where the wall leans, a second frame with y turned ``rim_lean_deg`` toward the horizontal (still
  inside the friction cone): a less tilted hand whose wide palm keeps clear of the table beside a
  flaring pan;
- **rim**: the wall's points in the pad's slab (``|x| < breadth / 2``, ``|y| < rim_wall_tol_m``)
  run up from p without a gap wider than ``gap_m`` to the rim (their highest, least z) within
  ``rim_reach_m``; the fingertips go ``rim_grip_m`` below it;
- **width** (counted under ``width``): the piece of points between the pads holding the wall (cut
  at the first gap wider than ``gap_m`` along y) is at most ``rim_max_span_m`` deep along y (a
  thin plate with its rounded edge, not a solid's side; the far face is hidden, so the far pad goes
  ``width_margin_m`` behind the seen surface); the hand opens that + 2 x margin;
- **grip** (counted under ``friction``): the wall runs on from p to the rim (``cross_coverage`` of
  ``cross_bin_m`` bins occupied) and at least ``min_contact_points`` of the piece have their normal
  in the friction cone about +y.

The far face is not observed, so these are half-antipodal candidates; the approach normal is -z
(the rim faces the palm). Collision, table and occlusion tests are those of every candidate.
"""

from __future__ import annotations

import numpy as np

from services.grasp_planner.cloud import piece_around_zero, piece_from_largest, segment_reduce
from services.grasp_planner.frames import FrameCandidates, SamplerConfig
from services.grasp_planner.gripper import ParallelJawHand


def wall_frames(normals: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(E, 3, 3) frames [x y z] closing through walls of unit ``normals`` (E, 3) (y = n) and coming down
    along them (z = ``-up`` projected onto the wall's tangent plane, normalised)."""
    y = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    z = -up[None, :] + (y @ up)[:, None] * y
    z /= np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
    return np.stack([np.cross(y, z), y, z], axis=2)


def lean_toward_horizontal(normals: np.ndarray, up: np.ndarray, lean_rad: float) -> np.ndarray:
    """(E, 3) unit ``normals`` (E, 3) turned by up to ``lean_rad`` toward their horizontal direction
    (not past it; a horizontal normal stays)."""
    elevation = np.arcsin(np.clip(normals @ up, -1.0, 1.0))
    horizontal = normals - (normals @ up)[:, None] * up
    horizontal /= np.maximum(np.linalg.norm(horizontal, axis=1, keepdims=True), 1e-12)
    turned = np.sign(elevation) * np.maximum(np.abs(elevation) - lean_rad, 0.0)
    return np.cos(turned)[:, None] * horizontal + np.sin(turned)[:, None] * up


def rim_candidates(points: np.ndarray, normals: np.ndarray, wall: np.ndarray, up: np.ndarray,
                   hand: ParallelJawHand, config: SamplerConfig) -> FrameCandidates:
    """Rim candidates (module docstring) at the ``wall`` point indices (W,) of the object ``points``
    (N, 3) with unit ``normals`` (N, 3) toward the camera; ``up`` (3,) the table normal."""
    wall = wall[np.abs(normals[wall] @ up) <= config.rim_max_up]
    lean = np.radians(config.rim_lean_deg)
    leaning = wall[np.abs(normals[wall] @ up) > np.sin(lean / 2)] if lean > 0 else wall[:0]
    closing = np.vstack([normals[wall], lean_toward_horizontal(normals[leaning], up, lean)])
    wall = np.concatenate([wall, leaning])
    n_cand = len(wall)
    if n_cand == 0:
        return FrameCandidates.empty()
    rot = wall_frames(closing, up)
    origin = points[wall]
    x, y, z = (rot[:, :, k] @ points.T - np.sum(rot[:, :, k] * origin, axis=1)[:, None] for k in range(3))  # (E, N)
    half_b, tol = hand.finger_breadth_m / 2, config.rim_wall_tol_m

    # the rim: the wall's run up from p (z <= 0) without a gap, its least z
    e, p = np.nonzero((np.abs(x) < half_b) & (np.abs(y) < tol) & (z <= 0) & (z >= -config.rim_reach_m))
    e, _, zs = piece_from_largest(e, p, z[e, p], config.gap_m)
    z_rim = segment_reduce(np.minimum, zs, e, n_cand, 0.0)
    n_bins = int(np.ceil(config.rim_reach_m / config.cross_bin_m)) + 1
    occupied = np.zeros((n_cand, n_bins), dtype=bool)
    occupied[e, np.clip((-zs / config.cross_bin_m).astype(int), 0, n_bins - 1)] = True
    bins_needed = np.clip(np.ceil(-z_rim / config.cross_bin_m), 1, n_bins)
    continuous = occupied.sum(axis=1) / bins_needed >= config.cross_coverage

    # the closing region with the fingertips rim_grip_m below the rim
    shift = z_rim + config.rim_grip_m - hand.tip_z_m  # (E,) the TCP's z in p's frame
    zc = z - shift[:, None]
    e, p = np.nonzero((np.abs(x) < half_b) & (zc >= hand.finger_base_z_m) & (zc <= hand.tip_z_m)
                      & (np.abs(y) <= hand.max_width_m))
    e, p, yp = piece_around_zero(e, p, y[e, p], config.gap_m)
    lo = segment_reduce(np.minimum, yp, e, n_cand, np.inf)
    hi = segment_reduce(np.maximum, yp, e, n_cand, -np.inf)
    span = hi - lo
    width = span + 2 * hand.width_margin_m
    width_ok = np.isfinite(span) & (span <= config.rim_max_span_m) & (width <= hand.max_width_m)
    cos_cone = 1.0 / np.sqrt(1.0 + config.mu**2)
    n_y = np.einsum("ij,ij->i", normals[p], rot[e, :, 1])
    in_cone = np.bincount(e[n_y > cos_cone], minlength=n_cand)
    grip_ok = continuous & (in_cone >= config.min_contact_points)
    ok = width_ok & grip_ok
    idx = np.nonzero(ok)[0]
    centre = origin[idx] + shift[idx, None] * rot[idx, :, 2] + ((lo[idx] + hi[idx]) / 2)[:, None] * rot[idx, :, 1]
    return FrameCandidates(rot[idx], centre, width[idx], -rot[idx, :, 2], origin[idx], n_cand,
                         int((~width_ok).sum()), int((width_ok & ~grip_ok).sum()))
