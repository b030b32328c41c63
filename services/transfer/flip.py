"""Which end is which: the sign of an alignment's main axis chosen by the shape along it.

Aligned without part centres (PCA axes, or upright on the table), an elongated tool fits its
exemplar about as well either way round: the chamfer distance of a partial view barely tells a
knife's handle end from its blade end, so the exemplar's held part can land on the working end.
The distribution of the surface along the axis does tell them apart (a head is heavier and wider
than a handle, a bowl than a stem), and it is measured on the partial view as on the exemplar:

* ``mass``: the share of the surface in each of :data:`PROFILE_BINS` slices along the main axis
  (the query's points: a depth camera samples what it sees about evenly; the exemplar's vertex
  areas);
* ``width``: the largest standard deviation across the axis within each slice, over the length
  (a partial view shows a part's full width across the line of sight).

:func:`end_preference` compares the query's profile with the exemplar's both ways round;
:func:`oriented` re-aligns with the ends swapped when the profile prefers the other end clearly
and the fit that way is not much worse. Pure numpy; the alignment itself is :func:`align`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from services.transfer.alignment import AlignmentResult, align

#: Slices along the main axis.
PROFILE_BINS = 10
#: Weight of the width profile (per cent of the length) against the mass profile (share) in the distance.
WIDTH_WEIGHT = 2.0
#: Only objects this much longer than wide (first over second principal standard deviation) have ends.
MIN_ELONGATION = 1.6
#: The exemplar's profile must differ from its reverse by this much (L1 distance) to have two ends.
MIN_ASYMMETRY = 0.15
#: The profile must prefer one end by this margin (see :func:`end_preference`) to overrule the fit.
MIN_MARGIN = 0.15
#: The swapped alignment is kept only when its chamfer is at most this multiple of the original's.
MAX_CHAMFER_RATIO = 1.6
#: Share of the points at either end whose centroid anchors the swapped alignment.
END_SHARE = 0.2
#: A candidate alignment's scale may differ from the ratio of the two objects' spreads along their
#: main axes by at most this factor (a one-sided chamfer rewards shrinking the query into a corner).
MAX_SCALE_RATIO = 1.6


@dataclass(frozen=True)
class AxialProfile:
    """``mass`` (B,) sums to 1 and ``width`` (B,) in lengths, from the negative end of ``axis`` (3,)."""

    axis: np.ndarray
    mass: np.ndarray
    width: np.ndarray

    def reversed(self) -> AxialProfile:
        return AxialProfile(-self.axis, self.mass[::-1], self.width[::-1])


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) a third of the area of the triangles (F, 3) around each vertex of (V, 3)."""
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    np.add.at(out, np.asarray(faces).ravel(), np.repeat(area / 3, 3))
    return out


def principal_directions(points: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted principal directions (3, 3) (rows, largest variance first) and their standard
    deviations (3,) of ``points`` (N, 3)."""
    p = np.asarray(points, dtype=np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    centred = p - w @ p
    evals, evecs = np.linalg.eigh((centred * w[:, None]).T @ centred)
    order = np.argsort(evals)[::-1]
    return evecs[:, order].T, np.sqrt(np.maximum(evals[order], 0.0))


def axial_profile(points: np.ndarray, axis: np.ndarray, weights: np.ndarray | None = None,
                  n_bins: int = PROFILE_BINS) -> AxialProfile:
    """The mass and width profile of ``points`` (N, 3) (``weights`` (N,): their surface shares)
    along ``axis`` (3,), over the points' extent along it."""
    p = np.asarray(points, dtype=np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    along = p @ axis
    length = max(float(np.ptp(along)), 1e-9)
    bins = np.clip(((along - along.min()) / length * n_bins).astype(int), 0, n_bins - 1)
    mass = np.bincount(bins, weights=w, minlength=n_bins)
    width = np.zeros(n_bins)
    across = p - np.outer(along, axis)
    for b in range(n_bins):
        sel = bins == b
        if sel.sum() >= 3 and w[sel].sum() > 0:
            width[b] = principal_directions(across[sel], w[sel])[1][0] / length
    return AxialProfile(axis, mass / max(float(mass.sum()), 1e-12), width)


def profile_distance(a: AxialProfile, b: AxialProfile) -> float:
    """L1 distance of two profiles read in the same direction (0 = the same shape along the axis)."""
    return float(np.abs(a.mass - b.mass).sum() + WIDTH_WEIGHT * np.abs(a.width - b.width).sum())


def end_preference(query: AxialProfile, exemplar: AxialProfile) -> float:
    """In [-1, 1]: > 0 when the query read along its axis fits the exemplar read along its own
    (the two axes point the same way), < 0 when it fits it reversed, 0 when both fit equally."""
    same, swapped = profile_distance(query, exemplar), profile_distance(query, exemplar.reversed())
    return (swapped - same) / max(same + swapped, 1e-12)


@dataclass(frozen=True)
class EndChoice:
    """Why :func:`oriented` kept or swapped an alignment: the profile's ``preference`` for the
    alignment's own end (> 0: it agrees), and ``swapped``."""

    preference: float
    swapped: bool
    reason: str


def _ends(points: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (3,) of the :data:`END_SHARE` of ``points`` (N, 3) at the negative and the positive
    end of ``axis`` (3,)."""
    along = points @ axis
    lo, hi = np.quantile(along, [END_SHARE, 1 - END_SHARE])
    return points[along <= lo].mean(axis=0), points[along >= hi].mean(axis=0)


def oriented(query: np.ndarray, exemplar: np.ndarray, exemplar_weights: np.ndarray | None,
             base: AlignmentResult) -> tuple[AlignmentResult, EndChoice]:
    """``base`` (an alignment of ``query`` (N, 3) on ``exemplar`` (V, 3) found without part centres)
    or, when the axial profiles clearly say the query lies the other way round on the exemplar, the
    alignment with the ends swapped (``method`` gains ``+flip``), if it fits within
    :data:`MAX_CHAMFER_RATIO`. ``exemplar_weights`` (V,): vertex areas (``None``: equal)."""
    q = np.asarray(query, dtype=np.float64)
    x = np.asarray(exemplar, dtype=np.float64)
    axes_e, std_e = principal_directions(x, exemplar_weights)
    axes_q, std_q = principal_directions(q)
    if min(std_e[0] / max(std_e[1], 1e-12), std_q[0] / max(std_q[1], 1e-12)) < MIN_ELONGATION:
        return base, EndChoice(0.0, False, "not elongated: no ends to tell apart")
    profile_e = axial_profile(x, axes_e[0], exemplar_weights)
    if profile_distance(profile_e, profile_e.reversed()) < MIN_ASYMMETRY:
        return base, EndChoice(0.0, False, "the exemplar looks the same from both ends")
    along = float((base.transform.rotation @ axes_q[0]) @ axes_e[0])
    if abs(along) < 0.5:
        return base, EndChoice(0.0, False, "the alignment does not lay the main axes together")
    sign = np.sign(along)
    preference = sign * end_preference(axial_profile(q, axes_q[0]), profile_e)
    if preference >= -MIN_MARGIN:
        return base, EndChoice(round(preference, 3), False, "the profile agrees or cannot tell")
    q_lo, q_hi = _ends(q, axes_q[0])
    e_lo, e_hi = _ends(x, axes_e[0])
    if sign > 0:  # the base laid +axis_q on +axis_e: the swap lays it on -axis_e
        e_lo, e_hi = e_hi, e_lo
    swapped = align(q, x, pairs=[("low", "low"), ("high", "high")], query_centres={"low": q_lo, "high": q_hi},
                    exemplar_centres={"low": e_lo, "high": e_hi})
    if swapped.chamfer > MAX_CHAMFER_RATIO * base.chamfer:
        return base, EndChoice(round(preference, 3), False,
                               f"the other end fits too badly (chamfer x{swapped.chamfer / base.chamfer:.1f})")
    return (replace(swapped, method=f"{base.method}+flip", axis_pairs=[]),
            EndChoice(round(preference, 3), True, "the profile along the main axis prefers the other end"))


def size_ratio(query: np.ndarray, exemplar: np.ndarray, exemplar_weights: np.ndarray | None = None) -> float:
    """The scale that makes ``query`` (N, 3) as long as ``exemplar`` (V, 3): the ratio of their
    standard deviations along their own main axes (a partial view keeps its length)."""
    return float(principal_directions(exemplar, exemplar_weights)[1][0]
                 / max(principal_directions(query)[1][0], 1e-12))


def choose(query: np.ndarray, exemplar: np.ndarray, exemplar_weights: np.ndarray | None,
           candidates: Sequence[AlignmentResult]) -> tuple[AlignmentResult, EndChoice]:
    """Of ``candidates`` (alignments of ``query`` on ``exemplar`` found without part centres: the
    principal axes, upright on the table), the best fitting whose scale is within
    :data:`MAX_SCALE_RATIO` of :func:`size_ratio` (all, if none is), then its end by :func:`oriented`."""
    ratio = size_ratio(query, exemplar, exemplar_weights)
    sized = [c for c in candidates if abs(np.log(c.transform.scale / ratio)) <= np.log(MAX_SCALE_RATIO)]
    best = min(sized or candidates, key=lambda c: c.chamfer)
    return oriented(query, exemplar, exemplar_weights, best)
