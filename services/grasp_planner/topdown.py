"""Top-down candidates across the local cross-section: thin parts lying flat on the table.

A spoon handle, a knife blade or a screwdriver shaft lying on the table is seen almost only from
above: its normals point up and its side faces are barely observed, so the edge candidates of
:mod:`.antipodal` (closing along an observed side normal) find nothing on it. A Franka hand picks
such a part by coming straight down and closing across its narrow width with the fingertips near
the table. Per approach point p (the sampler's farthest-point samples):

- **yaw**: the principal direction of the object points within ``top_down_radius_m`` of p in the table plane
  (2-D PCA) is the part's local axis; the hand closes across it (y perpendicular to the axis),
  along it (short stubs, ends) and at the ``top_down_yaws`` closing directions evenly spread from
  there (every 45 degrees by default): a blob-like head has no meaningful local axis, and a C-shaped
  one is taken across one jaw or across its solid back, whichever direction fits the hand; z points
  down the table normal;
- **width**: the piece of points in the finger slab (``|x| < breadth / 2``, any height) that holds
  p's projection, cut at the first gap wider than ``gap_m`` along y, spans ``[lo, hi]`` as seen
  from above, so unseen side faces do not matter. Beyond a far edge the part may run on unseen,
  but only within the shadow that edge casts from the camera down to the fingertips' height
  (anything farther out would be in view): ``[lo, hi]`` is widened by it, and the hand is centred
  on the result and opens it + 2 x margin. A tall object's hidden back casts a long shadow and gets
  no top-down grasp;
- **depth**: the fingertips go each of ``top_down_depths_m`` below the part's top (no lower than
  ``tip_clearance_m`` above the table) and only the points above them are between the pads; every
  depth that passes width and grip is a candidate, those whose fingertips lie within
  ``top_down_min_step_m`` of a deeper one's dropped: a spoon handle lying flat is taken down to the
  table, a bottle's cap only as deep as the cap, above the wide shoulder. The shallow pinches
  (1 cm, 6 mm) take a low part on the table (a wrench's 1.3 cm head) or a plate raised off it (a
  spatula's blade at its neck) by its top few millimetres: the shadow its far edge casts down to
  the fingertips is short, so the width fits where a deep grasp's does not, and a neighbouring
  lower part (the handle beside the head) stays below the fingertips. ``grip_m`` (the piece's rise
  above the fingertips) goes to the scorer, which gives a smaller contact a lower quality;
- **grip** (counted under ``friction``): the piece rises at least ``min_grip_m`` above the
  fingertips; its seen surface covers ``cross_coverage`` of ``[lo, hi]`` in ``cross_bin_m`` bins
  (one part between the pads, not two with air between); and its outline under each pad runs along
  the pad within the friction cone (slope <= mu) over at least half its breadth: a pad closing on
  the flank of a round outline (a 7 cm cylinder's off-centre chord) or on a corner would squeeze
  the part out.

The side contacts are not observed, so these are half-antipodal candidates (``full_antipodal`` is
false); the approach normal is the mean normal of the piece's top, which the palm faces.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from services.grasp_planner.cloud import piece_around_zero, segment_reduce, segment_sums, sort_by_candidate
from services.grasp_planner.frames import FrameCandidates, SamplerConfig
from services.grasp_planner.gripper import ParallelJawHand


def plane_basis(up: np.ndarray) -> np.ndarray:
    """(2, 3) two orthonormal directions spanning the plane normal to the unit vector ``up``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1)])


def local_axis_angles(plane_xy: np.ndarray, centres: np.ndarray, radius_m: float) -> np.ndarray:
    """(C,) angle in the plane of the principal direction of the points ``plane_xy`` (N, 2) within
    ``radius_m`` of each of ``centres`` (C, 2)."""
    balls = cKDTree(plane_xy).query_ball_point(centres, radius_m)
    c_idx = np.concatenate([np.full(len(b), k) for k, b in enumerate(balls)])
    p_idx = np.concatenate([np.asarray(b, dtype=np.int64) for b in balls])
    d = plane_xy[p_idx] - centres[c_idx]
    n = np.maximum(np.bincount(c_idx, minlength=len(centres)), 1)
    mean = segment_sums(c_idx, d, len(centres)) / n[:, None]
    d = d - mean[c_idx]
    sxx, syy, sxy = (np.bincount(c_idx, w, len(centres)) for w in (d[:, 0] ** 2, d[:, 1] ** 2, d[:, 0] * d[:, 1]))
    return 0.5 * np.arctan2(2 * sxy, sxx - syy)


def outline_in_friction_cones(e: np.ndarray, x: np.ndarray, y: np.ndarray, n: int, breadth_m: float,
                               mu: float, n_bins: int = 4) -> np.ndarray:
    """(n,) bool: on both sides the piece's outline under the pad runs along it within the friction
    cone: the least-squares slope of its extreme y over ``n_bins`` bins of the pad's breadth (along
    x) is at most ``mu``, and it covers at least two bins (a pad is not closed on a part's tip)."""
    k = np.clip(((x / breadth_m + 0.5) * n_bins).astype(int), 0, n_bins - 1)
    x_bin = ((np.arange(n_bins) + 0.5) / n_bins - 0.5) * breadth_m
    ok = np.ones(n, dtype=bool)
    for sign in (1.0, -1.0):
        extreme = np.full((n, n_bins), -np.inf)
        np.maximum.at(extreme.ravel(), e * n_bins + k, sign * y)  # flat: ufunc.at's fast path
        seen = np.isfinite(extreme)
        m = np.where(seen, extreme, 0.0)
        count = seen.sum(axis=1)
        x_mean = (seen * x_bin).sum(axis=1) / np.maximum(count, 1)
        dx = np.where(seen, x_bin - x_mean[:, None], 0.0)
        slope = (dx * m).sum(axis=1) / np.maximum((dx**2).sum(axis=1), 1e-12)
        ok &= (count >= 2) & (np.abs(slope) <= mu)
    return ok


def unseen_extent_m(edge: np.ndarray, outward: np.ndarray, camera: np.ndarray, up: np.ndarray, top: np.ndarray,
              tip: np.ndarray) -> np.ndarray:
    """(E,) how far beyond the seen ``edge`` points (E, 3) along ``outward`` (E, 3) the part may run
    unseen between the fingertips' height ``tip`` and its ``top`` (E,): the length of the shadow that
    the edge, raised to the top, casts from the ``camera`` on the plane at the fingertips' height.
    Anything farther out and below the top would be in view; ``inf`` where the camera is not above."""
    raised = edge + (top - edge @ up)[:, None] * up
    ray = raised - camera
    cam_above = camera @ up - top
    t = np.where(cam_above > 1e-6, (top - tip) / np.maximum(cam_above, 1e-6), np.inf)
    along = np.sum(ray * outward, axis=1)
    extent = np.zeros(len(edge))
    away = along > 0
    extent[away] = t[away] * along[away]
    return extent


def top_down_candidates(points: np.ndarray, normals: np.ndarray, approach: np.ndarray, up: np.ndarray,
                        table_offset_m: float | None, camera_position: np.ndarray, hand: ParallelJawHand,
                        config: SamplerConfig) -> FrameCandidates:
    """Top-down candidates (module docstring) at the approach points ``approach`` (A,) of the object
    ``points`` (N, 3) with ``normals`` (N, 3); ``up`` (3,) the table normal (or world z) and
    ``table_offset_m`` its plane offset (``None``: no table); ``camera_position`` (3,)."""
    basis = plane_basis(up)
    plane_xy = points @ basis.T  # (N, 2)
    height = points @ up  # (N,)
    theta = local_axis_angles(plane_xy, plane_xy[approach], config.top_down_radius_m)
    # closing across the local axis, along it, and at the turns between (y and -y are one grasp)
    n_yaw = max(2, config.top_down_yaws // 2 * 2)
    turns = np.pi / 2 + np.pi * np.arange(n_yaw) / n_yaw
    phi = np.concatenate([theta + t for t in turns])
    origin = np.tile(approach, n_yaw)
    y_dir = np.cos(phi)[:, None] * basis[0] + np.sin(phi)[:, None] * basis[1]  # (E, 3)
    z_dir = np.broadcast_to(-up, y_dir.shape)
    rot = np.stack([np.cross(y_dir, z_dir), y_dir, z_dir], axis=2)
    n_cand = len(phi)

    x_l, y_l = (rot[:, :, k] @ points.T - np.sum(rot[:, :, k] * points[origin], axis=1)[:, None]
                for k in range(2))  # (E, N) each, BLAS
    slab = (np.abs(x_l) < hand.finger_breadth_m / 2) & (np.abs(y_l) <= hand.max_width_m)
    e_slab, p_slab = np.nonzero(slab)
    pairs = sort_by_candidate(e_slab, p_slab, y_l[e_slab, p_slab])  # each depth keeps a subset in this order
    e, p, _ = piece_around_zero(*pairs, config.gap_m, presorted=True)
    top = segment_reduce(np.maximum, height[p], e, n_cand, -np.inf)

    # from the deepest reach up: every depth that fits and grips, fingertips a step above the last kept
    found = np.zeros(n_cand, dtype=bool)
    width_seen = np.zeros(n_cand, dtype=bool)
    last_tip = np.full(n_cand, -np.inf)
    kept: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for depth in sorted(config.top_down_depths_m, reverse=True):
        tip = top - depth
        if table_offset_m is not None:
            tip = np.maximum(tip, table_offset_m + config.tip_clearance_m)
        at = _at_tip_height(points, normals, height, rot, y_dir, origin, x_l, pairs, top, tip, up,
                            camera_position, hand, config)
        new = np.nonzero(at["ok"] & (tip >= last_tip + config.top_down_min_step_m))[0]
        kept.append((new, {k: v[new] for k, v in at.items()}))
        last_tip[new] = tip[new]
        found |= at["ok"]
        width_seen |= at["width_ok"]
    idx = np.concatenate([k for k, _ in kept])
    got = {key: np.concatenate([v[key] for _, v in kept]) for key in ("centre", "width", "normal", "contact", "grip")}
    n_width, n_grip = int((~width_seen).sum()), int((width_seen & ~found).sum())
    # tried: the frames rejected at every depth, and every kept depth of the others
    return FrameCandidates(rot[idx], got["centre"].reshape(-1, 3), got["width"], got["normal"].reshape(-1, 3),
                           got["contact"].reshape(-1, 3), n_width + n_grip + len(idx), n_width, n_grip, got["grip"])


def _at_tip_height(points: np.ndarray, normals: np.ndarray, height: np.ndarray, rot: np.ndarray, y_dir: np.ndarray,
                   origin: np.ndarray, x_l: np.ndarray, pairs: tuple[np.ndarray, ...], top: np.ndarray,
                   tip: np.ndarray, up: np.ndarray, camera_position: np.ndarray, hand: ParallelJawHand,
                   config: SamplerConfig) -> dict[str, np.ndarray]:
    """Width and grip of E top-down candidates with the fingertips at heights ``tip`` (E,): only the
    slab's points above the fingertips are between the pads; ``pairs`` the slab's (candidate, point,
    y) sorted by :func:`sort_by_candidate`. Returns per candidate ``width_ok``, ``ok`` and, where ok,
    ``centre`` (TCP), ``width``, ``normal`` (mean of the piece's top), ``contact``, ``grip`` (the
    piece's rise above the fingertips)."""
    n_cand = len(tip)
    e, p, y = pairs
    above = height[p] >= tip[e]
    e, p, y = piece_around_zero(e[above], p[above], y[above], config.gap_m, presorted=True)
    lo_seen = segment_reduce(np.minimum, y, e, n_cand, np.inf)
    hi_seen = segment_reduce(np.maximum, y, e, n_cand, -np.inf)
    top = np.where(np.isfinite(lo_seen), segment_reduce(np.maximum, height[p], e, n_cand, -np.inf), top)

    edge_lo, edge_hi = np.zeros((n_cand, 3)), np.zeros((n_cand, 3))
    at_lo, at_hi = y <= lo_seen[e], y >= hi_seen[e]
    edge_lo[e[at_lo]], edge_hi[e[at_hi]] = points[p[at_lo]], points[p[at_hi]]
    lo = lo_seen - unseen_extent_m(edge_lo, -y_dir, camera_position, up, top, tip)
    hi = hi_seen + unseen_extent_m(edge_hi, y_dir, camera_position, up, top, tip)
    span = hi - lo
    width = span + 2 * hand.width_margin_m
    width_ok = np.isfinite(span) & (span >= hand.min_width_m) & (width <= hand.max_width_m)

    n_bins = int(np.ceil(hand.max_width_m / config.cross_bin_m)) + 1
    occupied = np.zeros((n_cand, n_bins), dtype=bool)
    occupied[e, np.clip(((y - lo_seen[e]) / config.cross_bin_m).astype(int), 0, n_bins - 1)] = True
    bins_needed = np.clip(np.ceil(np.where(width_ok, hi_seen - lo_seen, 0.0) / config.cross_bin_m), 1, n_bins)
    grip_ok = ((top - tip >= config.min_grip_m) & (occupied.sum(axis=1) / bins_needed >= config.cross_coverage)
               & outline_in_friction_cones(e, x_l[e, p], y, n_cand, hand.finger_breadth_m, config.mu))

    base = points[origin] - height[origin][:, None] * up  # the approach point's foot on the plane through 0
    on_top = height[p] >= top[e] - config.contact_band_m
    mean_n = segment_sums(e[on_top], normals[p[on_top]], n_cand)
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
    centre = base + (tip + hand.tip_z_m)[:, None] * up + np.where(width_ok, (lo + hi) / 2, 0.0)[:, None] * y_dir
    return {"width_ok": width_ok, "ok": width_ok & grip_ok, "centre": centre, "width": width, "normal": mean_n,
            "contact": edge_hi, "grip": top - tip}
