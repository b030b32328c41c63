"""What the frame-based generators (:mod:`.topdown`, :mod:`.rim`) hand to the sampler: grasp frames
that passed the generator's own width and grip tests, before the hand tests every candidate faces."""

from __future__ import annotations

from dataclasses import dataclass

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
