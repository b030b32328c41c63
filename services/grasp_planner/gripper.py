"""The Franka hand as boxes in the grasp frame (origin = ``panda_hand_tcp``, z approach, y closing).

Dimensions are read off the collision boxes of ``panda.urdf`` (example-robot-data): the fingers
are mounted 0.0584 m and the TCP sits 0.1034 m in front of the hand flange, the finger pads end
0.1129 m in front of it; finger breadth 22 mm, thickness up to 26 mm from the pad face; the hand
body is about 0.20 x 0.06 x 0.06 m behind the finger base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ParallelJawHand:
    """A two-finger parallel-jaw gripper, metres, in the grasp frame.

    The closing region is ``|x| < finger_breadth_m / 2``, ``z in [tip_z_m - finger_length_m,
    tip_z_m]``, ``|y| < width / 2``; each finger is a box of ``finger_thickness_m`` outside it; the
    palm a box of ``palm_size_m`` (x, y, z) behind the finger base.
    """

    max_width_m: float = 0.08
    min_width_m: float = 0.002
    width_margin_m: float = 0.01
    tip_z_m: float = 0.0095
    finger_length_m: float = 0.0545
    finger_breadth_m: float = 0.022
    finger_thickness_m: float = 0.02
    palm_size_m: tuple[float, float, float] = (0.06, 0.20, 0.06)

    @property
    def finger_base_z_m(self) -> float:
        return self.tip_z_m - self.finger_length_m

    def finger_boxes(self, width_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes of the +y and -y fingers for openings (E,): two (E, 2, 3) arrays of (min, max) corners."""
        w = np.asarray(width_m, dtype=float)[:, None]
        bx, t = self.finger_breadth_m / 2, self.finger_thickness_m
        z0, z1 = self.finger_base_z_m, self.tip_z_m
        e = np.ones_like(w)
        plus = np.stack([np.hstack([-bx * e, w / 2, z0 * e]), np.hstack([bx * e, w / 2 + t, z1 * e])], axis=1)
        minus = np.stack([np.hstack([-bx * e, -w / 2 - t, z0 * e]), np.hstack([bx * e, -w / 2, z1 * e])], axis=1)
        return plus, minus

    def palm_box(self) -> np.ndarray:
        """(2, 3) min and max corners of the palm."""
        sx, sy, sz = self.palm_size_m
        z1 = self.finger_base_z_m
        return np.array([[-sx / 2, -sy / 2, z1 - sz], [sx / 2, sy / 2, z1]])

    def closing_region(self, points: np.ndarray, T_world_grasp: np.ndarray, width_m: float) -> np.ndarray:
        """(N,) bool: which of ``points`` (N, 3) world lie between the pads of the grasp ``T_world_grasp``
        (4, 4) opened to ``width_m``."""
        local = (np.asarray(points, dtype=float) - T_world_grasp[:3, 3]) @ T_world_grasp[:3, :3]
        return ((np.abs(local[:, 0]) < self.finger_breadth_m / 2) & (np.abs(local[:, 1]) < width_m / 2)
                & (local[:, 2] >= self.finger_base_z_m) & (local[:, 2] <= self.tip_z_m))

    def boxes(self, width_m: np.ndarray) -> np.ndarray:
        """(E, 3, 2, 3): the +y finger, the -y finger and the palm of each candidate."""
        plus, minus = self.finger_boxes(width_m)
        palm = np.broadcast_to(self.palm_box(), plus.shape)
        return np.stack([plus, minus, palm], axis=1)


FRANKA_HAND = ParallelJawHand()


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(..., 2, 3) min/max corners -> (..., 8, 3) all corners."""
    lo, hi = boxes[..., 0, :], boxes[..., 1, :]
    sel = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=bool)
    return np.where(sel, hi[..., None, :], lo[..., None, :])


def box_grid(boxes: np.ndarray, n: int = 3) -> np.ndarray:
    """(..., 2, 3) boxes -> (..., n**3, 3) points on a regular n x n x n grid spanning each box."""
    lo, hi = boxes[..., 0, :], boxes[..., 1, :]
    f = np.linspace(0.0, 1.0, n)
    grid = np.stack(np.meshgrid(f, f, f, indexing="ij"), axis=-1).reshape(-1, 3)
    return lo[..., None, :] + grid * (hi - lo)[..., None, :]


def points_in_boxes(points_local: np.ndarray, boxes: np.ndarray, pad_m: float = 0.0) -> np.ndarray:
    """(E, N, 3) points in each candidate's frame, (E, 2, 3) boxes -> (E, N) inside (dilated by ``pad_m``)."""
    lo = boxes[:, None, 0, :] - pad_m
    hi = boxes[:, None, 1, :] + pad_m
    return np.all((points_local >= lo) & (points_local <= hi), axis=-1)
