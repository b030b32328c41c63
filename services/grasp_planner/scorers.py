"""Grasp scorers: the quality q in [0, 1] of each candidate, behind a small Protocol and a registry.

``analytic`` (the default, notes §3.2 step 6): ``q = a * align * (0.5 + 0.5 * headroom) * contact``
with ``a`` = 1 for full and 0.5 for half-antipodal candidates, ``align = max(0, z · -n_a)`` (the palm
faces the surface at the approach point), ``headroom = clip((max_width - width) / 1 cm, 0, 1)`` and
``contact = 0.5 + 0.5 * clip(grip / 1 cm, 0, 1)``: a pinch whose held piece rises ``grip_m`` above the
fingertips less than 1 cm (a shallow top-down pinch, a thin plate) touches the pads over less of
their length and holds less (1 where the grip is unknown: the pads' whole length).

Learned scorers (Edge Grasp, GPD, Contact-GraspNet ...) score the same candidate list. They are
plug-ins found only when installed: a distribution that declares an entry point in the group
``aft_handover.grasp_scorers`` (``edge_grasp = my_pkg.scorer:make``, a factory taking the scorer's
options and returning a :class:`GraspScorer`) is listed and loaded on request; the factory raises
:class:`ScorerUnavailable` when its weights or packages are absent.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from services.grasp_planner.frames import GraspCandidates, ObservedScene
from services.grasp_planner.gripper import FRANKA_HAND, ParallelJawHand
from shared.registry import Registry

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "aft_handover.grasp_scorers"


class ScorerUnavailable(RuntimeError):
    """The scorer exists but cannot run here (package, weights or device missing)."""


@runtime_checkable
class GraspScorer(Protocol):
    """Maps candidates on an observed scene to a quality (E,) float64 in [0, 1]."""

    name: str

    def score(self, scene: ObservedScene, candidates: GraspCandidates) -> np.ndarray: ...


class AnalyticScorer:
    """The default, model-free quality of the module docstring."""

    name = "analytic"

    def __init__(self, hand: ParallelJawHand = FRANKA_HAND, headroom_m: float = 0.01,
                 full_grip_m: float = 0.01) -> None:
        self.hand = hand
        self.headroom_m = headroom_m
        self.full_grip_m = full_grip_m

    def score(self, scene: ObservedScene, candidates: GraspCandidates) -> np.ndarray:
        if len(candidates) == 0:
            return np.zeros(0)
        a = np.where(candidates.full_antipodal, 1.0, 0.5)
        approach = candidates.T_world_grasp[:, :3, 2]
        align = np.maximum(0.0, -np.sum(approach * candidates.approach_normal, axis=1))
        headroom = np.clip((self.hand.max_width_m - candidates.width_m) / self.headroom_m, 0.0, 1.0)
        grip = np.clip(np.nan_to_num(np.asarray(candidates.grip_m) / self.full_grip_m, nan=1.0), 0.0, 1.0)
        return a * align * (0.5 + 0.5 * headroom) * (0.5 + 0.5 * grip)


ScorerFactory = Callable[..., GraspScorer]
#: The scorers by name: ``analytic`` and the installed plug-ins of :data:`ENTRY_POINT_GROUP`.
SCORERS: Registry[ScorerFactory] = Registry("grasp scorer", entry_points=ENTRY_POINT_GROUP)
SCORERS.register("analytic", AnalyticScorer)


def make_scorer(name: str = "analytic", **options: Any) -> GraspScorer:
    """Build the scorer ``name``; :class:`~shared.registry.UnknownName` (a ``KeyError``,
    ``UNKNOWN_GRASP_SCORER``) if unknown, :class:`ScorerUnavailable` if it cannot load."""
    try:
        factory = SCORERS.get(name)
    except ImportError as exc:
        raise ScorerUnavailable(f"grasp scorer {name!r} cannot be imported: {exc}") from exc
    scorer = factory(**options)
    if not isinstance(scorer, GraspScorer):
        raise TypeError(f"factory of {name!r} returned {type(scorer).__name__}, not a GraspScorer")
    log.info("grasp scorer %s loaded", name)
    return scorer
