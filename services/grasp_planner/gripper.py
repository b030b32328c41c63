"""Boxes in the grasp frame (origin = ``panda_hand_tcp``, z approach, y closing): the hand's
corners, grids and point-in-box tests the planner's checks use.

The hand itself (:class:`~shared.robot.ParallelJawHand`, the Franka hand :data:`~shared.robot.FRANKA_HAND`)
is the kernel's robot model; it is imported here so the planner's modules find the hand beside the
box helpers.
"""

from __future__ import annotations

import numpy as np

from shared.robot import FRANKA_HAND, ParallelJawHand

__all__ = ["FRANKA_HAND", "ParallelJawHand", "box_corners", "box_grid", "inside_box", "points_in_boxes"]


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


def inside_box(coords: tuple[np.ndarray, ...], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per-axis coordinates ``coords`` (3 arrays of one shape S) within the corners ``lo``, ``hi`` ((3, ...)
    broadcastable to S, one axis each) -> S bool. Axis by axis: no (..., 3) temporaries to reduce."""
    inside = coords[0] >= lo[0]
    inside &= coords[0] <= hi[0]
    for k in (1, 2):
        inside &= coords[k] >= lo[k]
        inside &= coords[k] <= hi[k]
    return inside


def points_in_boxes(points_local: np.ndarray, boxes: np.ndarray, pad_m: float = 0.0) -> np.ndarray:
    """(E, N, 3) points in each candidate's frame, (E, 2, 3) boxes -> (E, N) inside (dilated by ``pad_m``)."""
    lo = boxes[:, None, 0, :] - pad_m
    hi = boxes[:, None, 1, :] + pad_m
    return inside_box(tuple(points_local[..., k] for k in range(3)), lo.transpose(2, 0, 1), hi.transpose(2, 0, 1))
