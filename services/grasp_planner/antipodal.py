"""Analytic antipodal grasp candidates on a partial cloud (Edge-Grasp geometry), vectorised with numpy.

Candidates: approach points p_a by farthest-point sampling; every point p_c in a ball around p_a
whose normal is roughly perpendicular to p_a's is a contact; the closing axis y is the normal at
p_c, the approach z the part of p_c - p_a orthogonal to it, and the grasp centre sits on the line
through p_a at the depth of p_c (drawn back by up to ``max_table_lift_m`` where the fingertips
would touch the table: the contact then lies toward the fingertips' end of the pads). Then each
candidate is re-centred on the span along y of the piece of surface it closes on (the closing-region
points from the contact down to the first gap wider than ``gap_m``), and tested in this
order (the first failure is what it is counted under):

- ``approach``: degenerate edge, depth outside (0, max_depth), approach from below the table;
- ``width``: span + 2 x margin above the hand's opening (or below its minimum). Where the seen far
  side ends at a silhouette (the view ray grazes it: |n · ray| < ``silhouette_cos``), the surface
  curves on out of sight: the span is extended to the far extreme of the circle fitted to
  y = centre + rho (n · y) near the far end (rho <= ``max_radius_m``, else rejected), so a 7 cm
  cylinder seen from any side needs its 9 cm;
- ``friction``: point-contact friction cones (mu): the contact jaw needs points whose normal lies in
  the cone about +y; the far jaw is *full antipodal* when the far extreme lies in the cone about -y,
  *half antipodal* (occlusion-aware) when it is unseen, no observed surface continues beyond the far
  extreme just outside the closing region, the crossing surface (|n·y| < 0.5) faces the palm within
  ``half_max_tilt_deg`` (the far finger slides down the unseen side, not into it), and either the
  far end is an observed edge (no silhouette, mean |n·y| < 0.5 there, and the crossing surface
  covers ``cross_coverage`` of the gap: a box's top face) or a curved silhouette as above with the
  seen surface continuous across the gap; otherwise rejected;
- ``collision``: observed points (object and scene) inside a finger or the palm;
- ``table``: a corner of a finger or the palm below the table plane + clearance;
- ``occlusion``: the contact-side finger or the palm lies behind an observed surface as seen from the
  camera (unknown space). The far finger is exempt: it is normally hidden behind the object.

:func:`sample_grasps` adds, at the same approach points, the top-down candidates of :mod:`.topdown`
(thin parts lying flat, whose side faces are barely seen): their width and grip tests are counted
under ``width`` and ``friction``, then the same collision and table tests apply (the table with
``tip_clearance_m``), and the occlusion test to the palm (their width already covers what the part
may hide). It adds the rim candidates of :mod:`.rim` (the fingers straddle a thin wall at its top
edge) at farthest-point samples of the wall points, counted the same way, with every hand test of
an edge candidate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from services.grasp_planner.cloud import (
    ZBuffer,
    farthest_point_sampling,
    piece_from_largest,
    segment_reduce,
    voxel_downsample,
)
from services.grasp_planner.frames import FrameCandidates, GraspCandidates, ObservedScene, SamplerConfig
from services.grasp_planner.gripper import (
    FRANKA_HAND,
    ParallelJawHand,
    box_corners,
    box_grid,
    inside_box,
)
from services.grasp_planner.rim import rim_candidates
from services.grasp_planner.topdown import top_down_candidates

REJECT_REASONS = ("approach", "width", "friction", "collision", "table", "occlusion")


@dataclass
class SampleResult:
    candidates: GraspCandidates
    n_sampled: int
    n_rejected: dict[str, int]


def _edges(points: np.ndarray, normals: np.ndarray, approach: np.ndarray, config: SamplerConfig,
           max_candidates: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(approach index, contact index) pairs: the approach points ``approach`` x ball neighbours whose
    normal is roughly perpendicular to the approach point's (|n_c · n_a| <= ``max_normal_dot``:
    otherwise the palm cannot face p_a), capped at random."""
    balls = cKDTree(points).query_ball_point(points[approach], config.ball_radius_m)
    a_idx = np.concatenate([np.full(len(b), a) for a, b in zip(approach, balls, strict=True)])
    c_idx = np.concatenate([np.asarray(b, dtype=np.int64) for b in balls])
    useful = np.abs(np.sum(normals[a_idx] * normals[c_idx], axis=1)) <= config.max_normal_dot
    a_idx, c_idx = a_idx[useful], c_idx[useful]
    if len(a_idx) > max_candidates:
        keep = rng.choice(len(a_idx), max_candidates, replace=False)
        a_idx, c_idx = a_idx[keep], c_idx[keep]
    return a_idx, c_idx


def _frames(p_a: np.ndarray, p_c: np.ndarray, n_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge-Grasp frames: rotations (E, 3, 3) [x y z], centres (E, 3) on the p_a line, depths (E,)."""
    v = p_c - p_a
    z = v - np.sum(v * n_c, axis=1, keepdims=True) * n_c
    depth = np.linalg.norm(z, axis=1)
    z = z / np.maximum(depth, 1e-12)[:, None]
    x = np.cross(n_c, z)
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    rot = np.stack([x, n_c, z], axis=2)
    return rot, p_a + depth[:, None] * z, depth


def _to_local_axes(points: np.ndarray, centre: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, ...]:
    """(N, 3) world points into each of E frames: their x, y and z, (N, E) contiguous each."""
    rotated = points @ rot.transpose(1, 0, 2).reshape(3, 3 * len(rot))  # (N, 3E): point n, frame e, axis k at 3e + k
    offset = np.einsum("ek,ekj->ej", centre, rot)
    return tuple(rotated[:, k::3] - offset[:, k] for k in range(3))


def _table_lift(rot: np.ndarray, centre: np.ndarray, table_normal: np.ndarray, table_offset_m: float,
                hand: ParallelJawHand, config: SamplerConfig) -> np.ndarray:
    """(E,) how far to draw each hand back along -z (at most ``max_table_lift_m``, keeping the contact on
    the pads) so that its lowest corner, at any opening, clears the table by the clearance."""
    boxes = np.concatenate([hand.boxes(np.array([0.0])), hand.boxes(np.array([hand.max_width_m]))], axis=1)
    corners = box_corners(boxes).reshape(-1, 3)  # (C, 3) in the grasp frame
    lowest = np.min((corners @ rot.transpose(0, 2, 1) + centre[:, None]) @ table_normal, axis=1) - table_offset_m
    rise = np.maximum(-(rot[:, :, 2] @ table_normal), 1e-6)  # height gained per metre drawn back
    lift = np.maximum(config.table_clearance_m - lowest, 0.0) / rise
    return np.where(lift <= config.max_table_lift_m, lift, 0.0)


def _check_closing_region(points: np.ndarray, normals: np.ndarray, grazing: np.ndarray, rot: np.ndarray,
                          centre: np.ndarray, y_c: np.ndarray, hand: ParallelJawHand,
                          config: SamplerConfig) -> dict[str, np.ndarray]:
    """Width, centring and friction of E candidates (``rot`` (E, 3, 3), ``centre`` (E, 3)) from the
    object ``points`` (N, 3) with ``normals`` (N, 3) and ``grazing`` (N,) |n · view ray|; ``y_c`` (E,)
    the contact's y. Works on the sparse (candidate, point) pairs of the finger slab. Returns per
    candidate: ``lo``, ``hi`` (the span along y, ``lo`` extrapolated past a silhouette),
    ``width_ok``, ``contact_ok``, ``full``, ``half``.
    """
    n_cand = len(y_c)
    z0, z1, b = hand.finger_base_z_m, hand.tip_z_m, config.beyond_m
    offset = np.einsum("ek,ekj->ej", centre, rot)  # the centre in each frame
    x, y, z = (rot[:, :, k] @ points.T for k in range(3))  # (E, N) each, BLAS
    for k, coord in enumerate((x, y, z)):
        coord -= offset[:, k:k + 1]
    pairs = np.flatnonzero(np.abs(x) < hand.finger_breadth_m / 2)  # flat (candidate, point) indices
    e_all, p_all = np.divmod(pairs, len(points))
    y_all, z_all = y.ravel().take(pairs), z.ravel().take(pairs)
    slab = ((z_all >= z0 - b) & (z_all <= z1 + b) & (y_all <= y_c[e_all] + hand.width_margin_m)
            & (y_all >= y_c[e_all] - hand.max_width_m - config.far_band_m - b))
    e_all, p_all, y_all, z_all = e_all[slab], p_all[slab], y_all[slab], z_all[slab]
    region = (z_all >= z0) & (z_all <= z1) & (y_all >= (y_c - hand.max_width_m)[e_all])
    # the piece of surface the fingers close on, from the contact side down to the first gap (not
    # the far wall of a mug seen through its opening)
    e, p, yr = piece_from_largest(e_all[region], p_all[region], y_all[region], config.gap_m)
    hi = segment_reduce(np.maximum, yr, e, n_cand, -np.inf)
    lo_seen = segment_reduce(np.minimum, yr, e, n_cand, np.inf)
    normals_p = normals[p]
    n_y = np.einsum("ij,ij->i", normals_p, rot[e, :, 1])
    n_z = np.einsum("ij,ij->i", normals_p, rot[e, :, 2])

    def count(mask: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        return np.bincount(e[mask], weights=None if weights is None else weights[mask], minlength=n_cand)

    def mean(mask: np.ndarray, values: np.ndarray) -> np.ndarray:
        return count(mask, values) / np.maximum(count(mask), 1)

    cos_cone = 1.0 / np.sqrt(1.0 + config.mu**2)
    near_lo = yr <= lo_seen[e] + config.far_band_m
    full = count(near_lo & (n_y < -cos_cone)) >= config.min_far_points
    far_n_y = mean(near_lo, n_y)
    # where the seen surface ends at a silhouette (the view grazes it), a convex surface curves on
    # unseen: fit y = centre + rho * (n · y) near the far end and extend it to n · y = -1
    silhouette = ~full & (mean(near_lo, grazing[p]) < config.silhouette_cos)
    fit = yr <= lo_seen[e] + config.curvature_window_m
    s1, sy, sc = count(fit), count(fit, yr), count(fit, n_y)
    syc, scc = count(fit, yr * n_y), count(fit, n_y * n_y)
    var = s1 * scc - sc**2
    rho = np.where(var > config.min_normal_spread * np.maximum(s1, 1) ** 2, (s1 * syc - sy * sc) / np.where(
        var > 0, var, 1.0), np.inf)
    curved_ok = silhouette & (rho > 0) & (rho <= config.max_radius_m)
    hidden = np.where(curved_ok, np.maximum(rho, 0.0) * np.clip(1.0 + far_n_y, 0.0, 2.0), 0.0)
    lo = lo_seen - hidden
    span = hi - lo
    width_ok = (np.isfinite(span) & (span >= hand.min_width_m) & (span + 2 * hand.width_margin_m <= hand.max_width_m)
                & ~(silhouette & ~curved_ok))

    near_hi = yr >= hi[e] - config.contact_band_m
    contact_ok = count(near_hi & (n_y > cos_cone)) >= config.min_contact_points
    n_bins = int(np.ceil(hand.max_width_m / config.cross_bin_m)) + 1
    crossing = np.abs(n_y) < 0.5
    bins = np.clip(((yr - lo_seen[e]) / config.cross_bin_m).astype(int), 0, n_bins - 1)
    seen_span = np.where(np.isfinite(hi - lo_seen), hi - lo_seen, 0)
    bins_needed = np.clip(np.ceil(seen_span / config.cross_bin_m), 1, n_bins)
    occupied = np.zeros((n_cand, n_bins), dtype=bool)
    occupied[e, bins] = True
    continuous = occupied.sum(axis=1) / bins_needed >= config.cross_coverage
    occupied[:] = False
    occupied[e[crossing], bins[crossing]] = True
    crosses = occupied.sum(axis=1) / bins_needed >= config.cross_coverage
    edge = lo_seen[e_all] - config.far_band_m
    beyond = (y_all < edge) & (y_all > edge - b)
    ends_at_lo = np.bincount(e_all[beyond], minlength=n_cand) == 0
    faces_palm = mean(crossing, n_z) < -np.cos(np.radians(config.half_max_tilt_deg))
    at_edge = ~silhouette & (np.abs(far_n_y) < 0.5) & crosses
    half = ~full & ends_at_lo & faces_palm & (at_edge | (curved_ok & continuous))
    return {"lo": lo, "hi": hi, "width_ok": width_ok, "contact_ok": contact_ok, "full": full, "half": half}


def _check_hand(rot: np.ndarray, centre: np.ndarray, width_m: np.ndarray, clouds: tuple[np.ndarray, ...],
                scene: ObservedScene, zbuf: ZBuffer, hand: ParallelJawHand, config: SamplerConfig, *,
                clearance_m: float, seen_boxes: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per candidate (E,): observed points inside a finger or the palm; a hand corner below the table
    + ``clearance_m``; one of the ``seen_boxes`` (0 the +y finger, 1 the -y finger, 2 the palm)
    behind an observed surface."""
    boxes = hand.boxes(width_m)  # (E, 3, 2, 3): +y finger, -y finger, palm
    hit = np.zeros(len(rot), dtype=bool)
    lo_hi = boxes.transpose(1, 2, 3, 0)  # (3 boxes, lo/hi, 3 axes, E)
    for cloud in clouds:
        if len(cloud):
            local = _to_local_axes(cloud, centre, rot)
            for lo, hi in lo_hi:
                hit |= inside_box(local, lo, hi).any(axis=0)
    rot_t = rot.transpose(0, 2, 1)
    below = np.zeros(len(rot), dtype=bool)
    if scene.table_normal is not None:
        corners = box_corners(boxes).reshape(len(rot), -1, 3) @ rot_t + centre[:, None]
        below = np.any(corners @ scene.table_normal - scene.table_offset_m < clearance_m - 1e-9, axis=1)
    samples = box_grid(boxes[:, list(seen_boxes)]).reshape(len(rot), -1, 3) @ rot_t + centre[:, None]
    hidden = np.any(zbuf.occluded(samples, config.occlusion_tol_m), axis=1)
    return hit, below, hidden


def _pass_hand_checks(rot: np.ndarray, centre: np.ndarray, width_m: np.ndarray, clouds: tuple[np.ndarray, ...],
                      scene: ObservedScene, zbuf: ZBuffer, hand: ParallelJawHand, config: SamplerConfig,
                      rejected: dict[str, int], *, clearance_m: float, seen_boxes: tuple[int, ...]) -> np.ndarray:
    """(E,) bool: the candidates that pass :func:`_check_hand`; the others are counted in ``rejected``."""
    if len(rot) == 0:
        return np.zeros(0, dtype=bool)
    hit, below, hidden = _check_hand(rot, centre, width_m, clouds, scene, zbuf, hand, config,
                                     clearance_m=clearance_m, seen_boxes=seen_boxes)
    rejected["collision"] += int(hit.sum())
    rejected["table"] += int((~hit & below).sum())
    rejected["occlusion"] += int((~hit & ~below & hidden).sum())
    return ~hit & ~below & ~hidden


def _poses(rot: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(E, 4, 4) from rotations (E, 3, 3) and origins (E, 3)."""
    T = np.tile(np.eye(4), (len(rot), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rot, centre
    return T


def sample_grasps(scene: ObservedScene, *, max_candidates: int = 2000, hand: ParallelJawHand = FRANKA_HAND,
                  config: SamplerConfig | None = None, seed: int = 0) -> SampleResult:
    """Edge candidates (at most ``max_candidates``) and top-down candidates (:mod:`.topdown`, two yaws
    per approach point) that pass every test of the module docstring, with the rejection counts of
    both."""
    config = config or SamplerConfig()
    rng = np.random.default_rng(seed)
    points, normals = voxel_downsample(scene.points, config.voxel_m, scene.normals)
    assert normals is not None
    obstacles, _ = voxel_downsample(scene.obstacles, config.voxel_m)
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    if len(points) < 2:
        return SampleResult(GraspCandidates.empty(), 0, rejected)

    approach = farthest_point_sampling(points, config.n_approach, int(rng.integers(len(points))))
    a_idx, c_idx = _edges(points, normals, approach, config, max_candidates, rng)
    n_sampled = len(a_idx)
    p_a, p_c, n_c = points[a_idx], points[c_idx], normals[c_idx]
    rot, centre, depth = _frames(p_a, p_c, n_c)
    up = scene.table_normal if scene.table_normal is not None else np.array([0.0, 0.0, 1.0])
    ok = ((np.linalg.norm(p_c - p_a, axis=1) > config.min_edge_m) & (depth > config.min_depth_m)
          & (depth < config.max_depth_m) & (rot[:, :, 2] @ up < config.max_approach_up))
    rejected["approach"] = int(np.sum(~ok))
    keep = np.nonzero(ok)[0]
    rot, centre, p_a, p_c = rot[keep], centre[keep], p_a[keep], p_c[keep]
    n_a = normals[a_idx[keep]]
    if scene.table_normal is not None:
        lift = _table_lift(rot, centre, scene.table_normal, scene.table_offset_m, hand, config)
        centre = centre - lift[:, None] * rot[:, :, 2]
    y_c = np.sum((p_c - centre) * rot[:, :, 1], axis=1)

    zbuf = ZBuffer.build(np.vstack([points, obstacles]), scene.camera_position, splat_m=config.voxel_m)
    rays = points - scene.camera_position
    grazing = np.abs(np.sum(normals * rays, axis=1)) / np.maximum(np.linalg.norm(rays, axis=1), 1e-12)
    clouds = (points, obstacles)
    out: list[GraspCandidates] = []
    for s in range(0, len(keep), config.chunk):
        sl = slice(s, s + config.chunk)
        r, c = rot[sl], centre[sl]
        res = _check_closing_region(points, normals, grazing, r, c, y_c[sl], hand, config)
        fail_width = ~res["width_ok"]
        fail_friction = ~fail_width & ~(res["contact_ok"] & (res["full"] | res["half"]))
        alive = ~fail_width & ~fail_friction
        rejected["width"] += int(fail_width.sum())
        rejected["friction"] += int(fail_friction.sum())
        idx = np.nonzero(alive)[0]
        if len(idx) == 0:
            continue
        mid = (res["lo"][idx] + res["hi"][idx]) / 2
        width = res["hi"][idx] - res["lo"][idx] + 2 * hand.width_margin_m
        r = r[idx]
        c = c[idx] + mid[:, None] * r[:, :, 1]
        good = _pass_hand_checks(r, c, width, clouds, scene, zbuf, hand, config, rejected,
                                 clearance_m=config.table_clearance_m, seen_boxes=(0, 2))
        g = sl.start + idx[good]
        out.append(GraspCandidates(_poses(r[good], c[good]), width[good], res["full"][idx][good], n_a[g], p_c[g]))

    def admit(frames: FrameCandidates, clearance_m: float, seen_boxes: tuple[int, ...]) -> None:
        """Count a generator's candidates and keep those that pass the hand tests (half antipodal)."""
        nonlocal n_sampled
        n_sampled += frames.n_sampled
        rejected["width"] += frames.n_width
        rejected["friction"] += frames.n_grip
        good = _pass_hand_checks(frames.rot, frames.centre, frames.width_m, clouds, scene, zbuf, hand, config,
                                 rejected, clearance_m=clearance_m, seen_boxes=seen_boxes)
        out.append(GraspCandidates(_poses(frames.rot[good], frames.centre[good]), frames.width_m[good],
                                   np.zeros(int(good.sum()), bool), frames.approach_normal[good],
                                   frames.contact[good], None if frames.grip_m is None else frames.grip_m[good]))

    # the top-down width covers the part's possible unseen extent (its shadow), so only the palm is
    # checked for occlusion
    admit(top_down_candidates(points, normals, approach, up,
                              None if scene.table_normal is None else scene.table_offset_m, scene.camera_position,
                              hand, config), config.tip_clearance_m, (2,))
    walls = np.nonzero(np.abs(normals @ up) <= config.rim_max_up)[0]
    if len(walls) and config.n_rim > 0:
        at = walls[farthest_point_sampling(points[walls], min(config.n_rim, len(walls)), int(rng.integers(len(walls))))]
        admit(rim_candidates(points, normals, at, up, hand, config), config.table_clearance_m, (0, 2))
    return SampleResult(GraspCandidates.concatenate(out), n_sampled, rejected)
