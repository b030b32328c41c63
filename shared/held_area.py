"""The held part's true edge inside the next coarse region: grow the held area along the part.

The reasoner labels whole slabs of equal length along the principal axis, so a part's edge falls
somewhere inside a slab and that slab goes to one part or the other: up to a slab's length of the
person's part (a wrench's handle where it meets the head) can sit in a slab labelled with the
working end, outside the human area, and a grasp there holds the person's part while the planner
calls it task compliant. The part goes on as long as its cross-section does: from each edge of the
held area that is not an end of the object, :func:`grow_along_part` walks into the neighbouring
slab in thin slices and adds them while their width (the cross-section's extent along the
object's second principal direction) stays within :data:`WIDTH_CHANGE_M` of the held part's at its
edge; it stops at the first slice that differs (the next part begins), that is nearly empty, or
after one slab length. The thickness is not compared: on a 2 mm slice of a partial depth view it is
what the camera sees of the side, a few points, and varies more than the parts differ.
"""

from __future__ import annotations

import numpy as np

#: A slice whose width differs from the held part's by more than this belongs to another part:
#: small beside the steps between the parts of a tool (a wrench's 2 cm handle and 5 cm head, a
#: screwdriver's 3 cm handle and 6 mm shaft), larger than the 1-2 mm a partial depth view's slice
#: width varies by.
WIDTH_CHANGE_M = 0.005
#: Slice length along the axis (m), and the length at the held area's edge its cross-section is
#: taken from.
SLICE_M = 0.002
EDGE_M = 0.01
#: Fewest points a slice needs to say anything about its cross-section.
MIN_SLICE_POINTS = 5


def width_m(points: np.ndarray, across: np.ndarray) -> float:
    """Robust extent (5th to 95th percentile) of ``points`` (M, 3) along the unit ``across`` (3,)."""
    return float(np.ptp(np.percentile(points @ across, [5, 95])))


def grow_along_part(points: np.ndarray, axis: np.ndarray, held: np.ndarray, slab_m: float, *,
                    change_m: float = WIDTH_CHANGE_M, slice_m: float = SLICE_M,
                    edge_m: float = EDGE_M) -> np.ndarray:
    """(N,) bool: the ``held`` (N,) points of the object cloud ``points`` (N, 3) and those the held
    part goes on into past either axial edge of the held area (along the unit ``axis`` (3,)), up to
    ``slab_m`` (the coarse regions' length) beyond it; see the module docstring."""
    P = np.asarray(points, dtype=float)
    out = np.asarray(held, dtype=bool).copy()
    if not out.any() or out.all() or slab_m <= 0:
        return out
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    off_axis = P - np.outer(P @ axis, axis)
    across = np.linalg.svd(off_axis - off_axis.mean(axis=0), full_matrices=False)[2][0]
    a = P @ axis
    lo, hi = float(a[out].min()), float(a[out].max())
    for edge, step in ((hi, 1.0), (lo, -1.0)):
        beyond = step * (a - edge)  # distance past this edge, outward
        if not (beyond > 0).any():
            continue  # the held area reaches this end of the object
        ref = out & (beyond > -edge_m)
        if ref.sum() < MIN_SLICE_POINTS:
            continue
        width = width_m(P[ref], across)
        for start in np.arange(0.0, slab_m, slice_m):
            piece = (beyond > start) & (beyond <= start + slice_m) & ~out
            if piece.sum() < MIN_SLICE_POINTS or abs(width_m(P[piece], across) - width) > change_m:
                break
            out |= piece
    return out
