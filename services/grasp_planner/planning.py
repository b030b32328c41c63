"""``plan_grasps``: candidates -> quality -> Eq. 1 -> distinct, feasible grasps, best first.

Fixed base: grasps are visited in order of J and kept when the Panda reaches both the pre-grasp
(``pregrasp_offset_m`` back along -z) and the grasp within its joint limits (the grasp or its flip
about the approach axis); dropping unreachable ones does not change the J of the others, so this lazy
walk keeps the same top-k as checking every candidate. Legged: ``q`` is quality times the angular
feasibility of :func:`selection.legged_feasibility`.

The plan is ``task_compliant`` when its chosen grasp's hand holds no human-area point
(:func:`selection.human_overlap`); otherwise (or with no grasp at all) it is not, and its grasps are
the best compromises (least overlap, then farthest from the area's centre).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.grasp_planner.antipodal import sample_grasps
from services.grasp_planner.checks import PlannerInputError, check_cloud, check_direction, check_pose
from services.grasp_planner.frames import ObservedScene, SamplerConfig
from services.grasp_planner.gripper import FRANKA_HAND, ParallelJawHand
from services.grasp_planner.kinematics import PandaKinematics, panda
from services.grasp_planner.scorers import GraspScorer
from services.grasp_planner.selection import (
    DEFAULT_WEIGHTS,
    Weights,
    contact_tiers,
    flip_about_approach,
    human_overlap,
    human_terms,
    legged_feasibility,
    objective,
    rank,
    select_distinct,
)
from shared.robot import PANDA_READY_Q, PREGRASP_OFFSET_M, offset_along_approach
from shared.wire.planner import PlannerErrorCode


@dataclass
class GraspPlan:
    """K ranked grasps (best first) with their Eq. 1 terms; see ``shared.wire.planner.PlanGraspReply``."""

    T_world_grasp: np.ndarray  # (K, 4, 4)
    width_m: np.ndarray  # (K,)
    s_heat: np.ndarray
    d_human: np.ndarray
    q: np.ndarray
    J: np.ndarray
    full_antipodal: np.ndarray
    human_overlap: np.ndarray  # (K,) human-area points inside the hand
    q_grasp: np.ndarray | None  # (K, 7), fixed base
    q_pregrasp: np.ndarray | None
    n_sampled: int
    n_rejected: dict[str, int]
    n_ranked: int = 0
    n_ik_checked: int = 0
    n_unreachable: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def task_compliant(self) -> bool:
        """A grasp was found and the chosen one's hand leaves the human area free."""
        return len(self.width_m) > 0 and int(self.human_overlap[0]) == 0


def reach_grasp(kin: PandaKinematics, T_world_grasp: np.ndarray, offset_m: float,
                q_seed: np.ndarray | None = None, restarts: int = 2) -> tuple[np.ndarray, np.ndarray] | None:
    """(q_pregrasp, q_grasp) when both are reachable within the joint limits, else ``None``."""
    pre = kin.ik(offset_along_approach(T_world_grasp, offset_m), q_seed, restarts=restarts)
    if not pre.success:
        return None
    grasp = kin.ik(T_world_grasp, pre.q, restarts=restarts)
    if not grasp.success:
        return None
    return pre.q, grasp.q


@dataclass(frozen=True)
class GraspQuery:
    """What to plan on, world frame: the object cloud ``points`` (N, 3) with ``normals`` (N, 3) toward
    the camera, the affordance ``human_heat`` (N,) and ``human_area`` (N,), the ``camera_position``
    (3,); ``table`` = (normal (3,), offset) of the plane ``normal · p = offset`` or ``None``;
    ``scene_points`` (M, 3) other obstacles; the platform and, legged, its current end-effector pose
    ``T_world_ee`` (4, 4)."""

    points: np.ndarray
    normals: np.ndarray
    human_heat: np.ndarray
    human_area: np.ndarray
    camera_position: np.ndarray
    table: tuple[np.ndarray, float] | None = None
    scene_points: np.ndarray | None = None
    platform: Literal["fixed", "legged"] = "fixed"
    T_world_ee: np.ndarray | None = None


@dataclass(frozen=True)
class PlannerConfig:
    """How to plan: the Eq. 1 ``weights``, at most ``max_candidates`` sampled (with ``seed``), ``top_k``
    distinct grasps kept, at most ``max_ik_checks`` IK checks, the pre-grasp ``pregrasp_offset_m``
    back along -z, the hand and the sampler's settings (``None``: its defaults)."""

    weights: Weights = DEFAULT_WEIGHTS
    max_candidates: int = 2000
    top_k: int = 10
    seed: int = 0
    pregrasp_offset_m: float = PREGRASP_OFFSET_M
    max_ik_checks: int = 60
    hand: ParallelJawHand = FRANKA_HAND
    sampler: SamplerConfig | None = None


def plan_grasps(query: GraspQuery, *, scorer: GraspScorer, config: PlannerConfig = PlannerConfig(),
                kin: PandaKinematics | None = None) -> GraspPlan:
    """Rank grasps on the ``query``'s cloud with the ``scorer``'s quality (``kin``: the Panda's
    kinematics, loaded once when ``None``); raises :class:`PlannerInputError`."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    points, human_heat, human_area, table = query.points, query.human_heat, query.human_area, query.table
    hand, weights = config.hand, config.weights
    unit_normals = check_cloud(points, query.normals, ("human_heat", human_heat), ("human_area", human_area))
    T_world_ee = query.T_world_ee
    if query.platform == "legged":
        if T_world_ee is None:
            raise PlannerInputError(PlannerErrorCode.MISSING_FIELD, "the legged platform needs current_ee_pose",
                                    {"field": "current_ee_pose"})
        T_world_ee = check_pose(T_world_ee, "current_ee_pose")
    table_normal = None if table is None else check_direction(table[0], "table.normal")
    obstacles = np.zeros((0, 3)) if query.scene_points is None else np.asarray(query.scene_points, dtype=float)
    scene = ObservedScene(np.asarray(points, dtype=float), unit_normals, np.asarray(query.camera_position, dtype=float),
                          obstacles, table_normal, 0.0 if table is None else float(table[1]))

    sampled = sample_grasps(scene, max_candidates=config.max_candidates, hand=hand, config=config.sampler,
                           seed=config.seed)
    cands = sampled.candidates
    t1 = time.perf_counter()
    timings["sample_ms"] = (t1 - t0) * 1e3
    quality = np.clip(np.asarray(scorer.score(scene, cands), dtype=float), 0.0, 1.0)
    T = cands.T_world_grasp
    if query.platform == "legged":
        assert T_world_ee is not None
        feasibility, T = legged_feasibility(T, T_world_ee)
        quality = quality * feasibility
    t2 = time.perf_counter()
    timings["score_ms"] = (t2 - t1) * 1e3
    s_heat, d_human = human_terms(T, cands.width_m, scene.points, human_heat, human_area, hand=hand)
    J = objective(s_heat, d_human, quality, weights)
    overlap = human_overlap(T, cands.width_m, scene.points, human_area, hand=hand)
    tiers = (contact_tiers(T, cands.width_m, scene.points, human_area, s_heat, weights.clearance_m, hand=hand,
                           overlap=overlap) if weights.free_first else None)
    order = rank(J, tiers, overlap, d_human)
    t3 = time.perf_counter()
    timings["select_ms"] = (t3 - t2) * 1e3

    q_grasp = q_pregrasp = None
    if query.platform == "fixed":
        kin = kin or panda()
        reached: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def reachable(i: int) -> bool:
            for pose in (T[i], flip_about_approach(T[i])):
                found = reach_grasp(kin, pose, config.pregrasp_offset_m, PANDA_READY_Q)
                if found is not None:
                    T[i] = pose
                    reached[i] = found
                    return True
            return False

        chosen = select_distinct(T, order, config.top_k, accept=reachable, max_checks=config.max_ik_checks)
        q_pregrasp = np.array([reached[i][0] for i in chosen.kept]).reshape(-1, 7)
        q_grasp = np.array([reached[i][1] for i in chosen.kept]).reshape(-1, 7)
    else:
        chosen = select_distinct(T, order, config.top_k)
    timings["ik_ms"] = (time.perf_counter() - t3) * 1e3
    timings["total_ms"] = (time.perf_counter() - t0) * 1e3
    k = np.asarray(chosen.kept, dtype=np.int64)
    return GraspPlan(T[k], cands.width_m[k], s_heat[k], d_human[k], quality[k], J[k], cands.full_antipodal[k],
                     overlap[k], q_grasp, q_pregrasp, sampled.n_sampled, sampled.n_rejected, n_ranked=len(cands),
                     n_ik_checked=chosen.n_checked, n_unreachable=chosen.n_refused, timings_ms=timings)
