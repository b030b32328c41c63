"""The sampler's types, imported by the sampler (:mod:`.antipodal`), its generators (:mod:`.topdown`,
:mod:`.rim`), the scorers and the planner: its settings (:class:`SamplerConfig`), what it sees
(:class:`ObservedScene`), what the frame-based generators hand it (:class:`FrameCandidates`: grasp
frames that passed the generator's own width and grip tests, before the hand tests every candidate
faces) and what it returns (:class:`GraspCandidates`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FrameCandidates:
    """E candidates: rotations ``rot`` (E, 3, 3) [x y z], ``centre`` (E, 3) (``panda_hand_tcp``),
    ``width_m`` (E,), ``approach_normal`` (E, 3) the surface normal the palm faces, ``contact`` (E, 3)
    a seen contact point; ``n_sampled`` tried, ``n_width`` and ``n_grip`` rejected (counted under the
    sampler's ``width`` and ``friction``); ``grip_m`` (E,) how far the held piece reaches up the pads
    from the fingertips, where the generator knows it (``None``: the pads' whole length)."""

    rot: np.ndarray
    centre: np.ndarray
    width_m: np.ndarray
    approach_normal: np.ndarray
    contact: np.ndarray
    n_sampled: int
    n_width: int
    n_grip: int
    grip_m: np.ndarray | None = None

    @classmethod
    def empty(cls) -> FrameCandidates:
        return cls(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), 0, 0, 0)


@dataclass(frozen=True)
class SamplerConfig:
    """Defaults of notes §3.2 for the Franka hand; metres. ``top_down_radius_m``, ``top_down_depths_m``,
    ``top_down_yaws``, ``top_down_min_step_m``,
    ``tip_clearance_m`` and ``min_grip_m`` are those of the top-down candidates (:mod:`.topdown`): a vertical descent
    meets the table with the fingertips' flat faces, so they may come closer to it than the corners
    of a tilted hand (``table_clearance_m``); ``n_rim`` wall points (farthest-point samples) and the
    ``rim_*`` bounds are those of the rim candidates (:mod:`.rim`)."""

    voxel_m: float = 0.004
    n_approach: int = 48
    ball_radius_m: float = 0.05
    min_edge_m: float = 0.003
    min_depth_m: float = 0.002
    max_depth_m: float = 0.04
    max_approach_up: float = 0.1
    max_normal_dot: float = 0.7
    mu: float = 0.5
    min_contact_points: int = 3
    contact_band_m: float = 0.005
    far_band_m: float = 0.004
    min_far_points: int = 2
    cross_bin_m: float = 0.005
    cross_coverage: float = 0.8
    beyond_m: float = 0.01
    gap_m: float = 0.015
    half_max_tilt_deg: float = 30.0
    silhouette_cos: float = 0.35
    curvature_window_m: float = 0.015
    min_normal_spread: float = 0.01
    max_radius_m: float = 0.05
    table_clearance_m: float = 0.005
    max_table_lift_m: float = 0.009
    occlusion_tol_m: float = 0.01
    chunk: int = 256
    top_down_radius_m: float = 0.03
    top_down_depths_m: tuple[float, ...] = (0.04, 0.025, 0.015, 0.01, 0.006)
    top_down_yaws: int = 4
    top_down_min_step_m: float = 0.002
    tip_clearance_m: float = 0.001
    min_grip_m: float = 0.001
    n_rim: int = 32
    rim_max_up: float = 0.9
    rim_wall_tol_m: float = 0.006
    rim_max_span_m: float = 0.012
    rim_reach_m: float = 0.05
    rim_grip_m: float = 0.02
    rim_lean_deg: float = 20.0


@dataclass(frozen=True)
class ObservedScene:
    """What the sampler sees, world frame: the object's cloud with normals (toward the camera), the
    camera position, other obstacles and the table plane ``normal · p = offset``."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3) unit
    camera_position: np.ndarray  # (3,)
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3)
    table_normal: np.ndarray | None = None  # (3,) unit
    table_offset_m: float = 0.0


@dataclass(frozen=True)
class GraspCandidates:
    """E candidates: ``T_world_grasp`` (E, 4, 4), ``width_m`` (E,), ``full_antipodal`` (E,),
    ``approach_normal`` (E, 3) the surface normal the palm faces (at p_a; for a top-down candidate
    the mean over the part's top), ``contact`` (E, 3) p_c (top-down: the seen +y extreme),
    ``grip_m`` (E,) how far the held piece reaches up the pads from the fingertips (NaN: unknown,
    taken as the pads' whole length; a shallow top-down pinch knows it)."""

    T_world_grasp: np.ndarray
    width_m: np.ndarray
    full_antipodal: np.ndarray
    approach_normal: np.ndarray
    contact: np.ndarray
    grip_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.grip_m is None:
            object.__setattr__(self, "grip_m", np.full(len(self.width_m), np.nan))

    def __len__(self) -> int:
        return len(self.width_m)

    def take(self, idx: np.ndarray) -> GraspCandidates:
        return GraspCandidates(*(getattr(self, f)[idx] for f in _CANDIDATE_FIELDS))

    @classmethod
    def empty(cls) -> GraspCandidates:
        return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3)))

    @classmethod
    def concatenate(cls, parts: list[GraspCandidates]) -> GraspCandidates:
        """All candidates of ``parts`` in order."""
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(c, f) for c in parts]) for f in _CANDIDATE_FIELDS))


_CANDIDATE_FIELDS = ("T_world_grasp", "width_m", "full_antipodal", "approach_normal", "contact", "grip_m")
