"""Task-compliant grasp selection, paper Eq. 1 with the sign that keeps the robot away from the person's area.

``J = w_heat * s_heat + w_dist * (1 - d_human) + w_feas * (1 - q)``, lowest is best, where

- ``s_heat`` in [0, 1]: heat-weighted fraction of the human-area points inside the hand's volume
  (closing region, fingers and palm, dilated by ``pad_m``);
- ``d_human`` in [0, 1]: distance from the grasp centre to the (heat-weighted) human-area centre over
  the object's extent (its bounding-box diagonal); 1 when there is no human area;
- ``q`` in [0, 1]: grasp quality times feasibility.

With the paper's weights (1.0, 0.05, 1.0) distance is a tie-breaker: 5 points of overlap outweigh
its whole range.

``free_first`` (default on) ranks every grasp that leaves the human area untouched (``s_heat = 0``)
before any grasp that touches it, so Eq. 1 trades overlap against quality only where no free grasp
exists; and among the untouching, those whose hand stays ``clearance_m`` (2 cm) clear of the area
first. Without it a large human area (a whole handle) makes a touch cheap: ``s_heat`` is a fraction
of that area, and 30 of 1,000 handle points cost less than a few points of quality. The clearance
leaves room for the person's fingers, and for the predicted area's own error at its edge (a part
boundary cut by a coarse region).

**Task compliance.** A grasp is *task compliant* when its hand itself (closing region, fingers and
palm, not dilated) holds no human-area point (``human_overlap`` = 0). Grasps that do hold some rank
last (tier 3), and among them the best compromise first: the least overlap, then the farthest from
the area's centre (quality does not buy overlap there); the planner's reply says whether its
chosen grasp is compliant, so no caller hands the person's part over unawares.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.grasp_planner.gripper import FRANKA_HAND, ParallelJawHand, points_in_boxes


@dataclass(frozen=True)
class Weights:
    w_heat: float = 1.0
    w_dist: float = 0.05
    w_feas: float = 1.0
    free_first: bool = True
    clearance_m: float = 0.02


DEFAULT_WEIGHTS = Weights()


def human_weights(human_heat: np.ndarray, human_area: np.ndarray) -> np.ndarray:
    """(N,) weight of each point in the human area: its heat, or 1 where the area carries no heat."""
    area = np.asarray(human_area, dtype=bool)
    w = np.where(area, np.clip(np.asarray(human_heat, dtype=float), 0.0, 1.0), 0.0)
    return w if w.sum() > 0 else area.astype(float)


def hand_volume_boxes(width_m: np.ndarray, hand: ParallelJawHand = FRANKA_HAND) -> np.ndarray:
    """(E, 2, 2, 3): the closing region with both fingers, and the palm, per candidate (grasp frame)."""
    w = np.asarray(width_m, dtype=float)
    bx, t = hand.finger_breadth_m / 2, hand.finger_thickness_m
    fingers = np.zeros((len(w), 2, 3))
    fingers[:, 0] = np.stack([np.full_like(w, -bx), -w / 2 - t, np.full_like(w, hand.finger_base_z_m)], axis=1)
    fingers[:, 1] = np.stack([np.full_like(w, bx), w / 2 + t, np.full_like(w, hand.tip_z_m)], axis=1)
    palm = np.broadcast_to(hand.palm_box(), fingers.shape)
    return np.stack([fingers, palm], axis=1)


def hand_overlap(T_world_grasp: np.ndarray, width_m: np.ndarray, points: np.ndarray, weights: np.ndarray, *,
                 hand: ParallelJawHand = FRANKA_HAND, pad_m: float = 0.01, chunk: int = 512) -> np.ndarray:
    """(E,) summed ``weights`` (P,) of the ``points`` (P, 3) inside each grasp's hand volume dilated by ``pad_m``."""
    boxes = hand_volume_boxes(width_m, hand)
    t = T_world_grasp[:, :3, 3]
    out = np.zeros(len(T_world_grasp))
    for s in range(0, len(T_world_grasp), chunk):
        R, c = T_world_grasp[s:s + chunk, :3, :3], t[s:s + chunk]
        local = (points[None] - c[:, None]) @ R
        inside = points_in_boxes(local, boxes[s:s + chunk, 0], pad_m) | points_in_boxes(local, boxes[s:s + chunk, 1],
                                                                                          pad_m)
        out[s:s + chunk] = inside @ weights
    return out


def human_terms(T_world_grasp: np.ndarray, width_m: np.ndarray, points: np.ndarray, human_heat: np.ndarray,
                human_area: np.ndarray, *, hand: ParallelJawHand = FRANKA_HAND, pad_m: float = 0.01,
                chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """``s_heat`` (E,) and ``d_human`` (E,) of E grasps on the object ``points`` (N, 3)."""
    e = len(T_world_grasp)
    weights = human_weights(human_heat, human_area)
    total = weights.sum()
    if e == 0 or total <= 0:
        return np.zeros(e), np.ones(e)
    idx = np.nonzero(weights > 0)[0]
    hp, hw = np.asarray(points, dtype=float)[idx], weights[idx]
    centre = hw @ hp / total
    extent = max(float(np.linalg.norm(np.ptp(points, axis=0))), 1e-6)
    d_human = np.clip(np.linalg.norm(T_world_grasp[:, :3, 3] - centre, axis=1) / extent, 0.0, 1.0)
    s_heat = hand_overlap(T_world_grasp, width_m, hp, hw, hand=hand, pad_m=pad_m, chunk=chunk) / total
    return s_heat, d_human


def human_overlap(T_world_grasp: np.ndarray, width_m: np.ndarray, points: np.ndarray, human_area: np.ndarray, *,
                  hand: ParallelJawHand = FRANKA_HAND) -> np.ndarray:
    """(E,) int: how many human-area points of ``points`` (N, 3) lie inside each grasp's hand (closing
    region, fingers and palm, not dilated); 0 = the grasp is task compliant."""
    area = np.asarray(human_area, dtype=bool)
    if len(T_world_grasp) == 0 or not area.any():
        return np.zeros(len(T_world_grasp), dtype=np.int64)
    inside = hand_overlap(T_world_grasp, np.asarray(width_m), np.asarray(points, dtype=float)[area],
                          np.ones(int(area.sum())), hand=hand, pad_m=0.0)
    return np.rint(inside).astype(np.int64)


def contact_tiers(T_world_grasp: np.ndarray, width_m: np.ndarray, points: np.ndarray, human_area: np.ndarray,
                  s_heat: np.ndarray, clearance_m: float, *, hand: ParallelJawHand = FRANKA_HAND,
                  overlap: np.ndarray | None = None) -> np.ndarray:
    """(E,) int for ``free_first``: 0 = the hand volume stays ``clearance_m`` clear of every human-area
    point, 1 = it does not touch the area (``s_heat`` (E,) = 0), 2 = it touches, 3 = the hand itself
    holds human-area points (``overlap`` (E,) > 0, :func:`human_overlap`; not task compliant)."""
    tiers = np.where(np.asarray(s_heat) > 0, 2, 1)
    if overlap is not None:
        tiers[np.asarray(overlap) > 0] = 3
    area = np.asarray(human_area, dtype=bool)
    free = np.nonzero(tiers == 1)[0]
    if len(free) == 0 or not area.any():
        return np.where(tiers == 1, 0, tiers)
    near = hand_overlap(T_world_grasp[free], np.asarray(width_m)[free], np.asarray(points, dtype=float)[area],
                        np.ones(int(area.sum())), hand=hand, pad_m=clearance_m)
    tiers[free[near == 0]] = 0
    return tiers


def objective(s_heat: np.ndarray, d_human: np.ndarray, q: np.ndarray, weights: Weights = DEFAULT_WEIGHTS) -> np.ndarray:
    """Eq. 1 with the distance term as a cost: (E,) J, lowest is best."""
    return weights.w_heat * s_heat + weights.w_dist * (1.0 - d_human) + weights.w_feas * (1.0 - q)


def rank(J: np.ndarray, tiers: np.ndarray | None = None, overlap: np.ndarray | None = None,
         d_human: np.ndarray | None = None) -> np.ndarray:
    """Indices from best (lowest J) to worst; ties keep their order. With ``tiers`` (E,) int (e.g.
    :func:`contact_tiers`), every grasp of a lower tier ranks before every grasp of a higher one;
    within tier 3 (not compliant), given ``overlap`` and ``d_human`` (E,), the least overlap first,
    then the farthest from the human area's centre."""
    if tiers is None:
        return np.argsort(J, kind="stable")
    tiers = np.asarray(tiers)
    if overlap is None or d_human is None:
        return np.lexsort((J, tiers))
    compromise = tiers == 3
    return np.lexsort((np.where(compromise, -np.asarray(d_human), J), np.where(compromise, overlap, 0), tiers))


def flip_about_approach(T: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp turned 180 degrees about its approach axis (x, y negated)."""
    out = np.array(T, dtype=float, copy=True)
    out[..., :3, 0:2] *= -1.0
    return out


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad) between rotations (..., 3, 3) and (3, 3)."""
    cos = (np.einsum("...ij,ij->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def legged_feasibility(T_world_grasp: np.ndarray, T_world_ee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Legged platform: feasibility ``1 - angle / pi`` (E,) from the angular deviation between each
    grasp and the current end-effector orientation, using the closer of each grasp and its flip;
    returns it with the grasps (E, 4, 4) so flipped."""
    flipped = flip_about_approach(T_world_grasp)
    a = rotation_angle(T_world_grasp[:, :3, :3], T_world_ee[:3, :3])
    b = rotation_angle(flipped[:, :3, :3], T_world_ee[:3, :3])
    use_flip = b < a
    chosen = np.where(use_flip[:, None, None], flipped, T_world_grasp)
    return 1.0 - np.minimum(a, b) / np.pi, chosen


@dataclass
class Selection:
    """Result of :func:`select_distinct`: kept indices (best first), how many were checked and refused."""

    kept: list[int]
    n_checked: int = 0
    n_refused: int = 0


def is_near(T: np.ndarray, others: np.ndarray, distance_m: float, angle_deg: float) -> bool:
    """``T`` (4, 4) lies within ``distance_m`` and ``angle_deg`` of one of ``others`` (K, 4, 4), a grasp and
    its flip about the approach axis counting as the same."""
    if len(others) == 0:
        return False
    near = np.linalg.norm(others[:, :3, 3] - T[:3, 3], axis=1) < distance_m
    if not near.any():
        return False
    R, close = T[:3, :3], others[near]
    angles = np.minimum(rotation_angle(close[:, :3, :3], R),
                        rotation_angle(flip_about_approach(close)[:, :3, :3], R))
    return bool(np.any(angles < np.radians(angle_deg)))


def select_distinct(T_world_grasp: np.ndarray, order: np.ndarray, max_kept: int, *,
                    accept: Callable[[int], bool] | None = None, max_checks: int | None = None,
                    distance_m: float = 0.01, angle_deg: float = 15.0) -> Selection:
    """Non-maximum suppression with a check: walk ``order`` (best first), skip near-duplicates of kept
    grasps, keep those ``accept(i)`` approves (e.g. reachable), until ``max_kept`` are kept or
    ``max_checks`` were checked."""
    out = Selection(kept=[])
    for i in order:
        if len(out.kept) >= max_kept or (max_checks is not None and out.n_checked >= max_checks):
            break
        if is_near(T_world_grasp[i], T_world_grasp[out.kept], distance_m, angle_deg):
            continue
        if accept is not None:
            out.n_checked += 1
            if not accept(int(i)):
                out.n_refused += 1
                continue
        out.kept.append(int(i))
    return out
