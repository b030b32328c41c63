"""Which of the poses found without part centres to keep: the one whose size fits.

Aligned without part centres, :func:`services.transfer.alignment.align` finds candidates (the
principal axes, both signs; upright on the table, each exemplar direction as up) and scores them by
the one-sided chamfer distance of the query to the exemplar. That score rewards shrinking: the
upright search stood lying tools on their end, scaled the query about tenfold down into the
exemplar's cross-section (chamfer under a millimetre) and the whole object then took the held
part's label. A candidate is kept only when its scale agrees with the ratio of the two objects'
spreads along their main axes (a partial view keeps an object's length); of those, the best fit.

The end of an elongated tool (which way round it lies on the exemplar) is left to the chamfer: a
profile of mass and width along the main axis was tried for it (commit 3100e3e) and turned correct
alignments round on the benchmark's own-class knife and cross-class on a knife via the screwdriver.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.transfer.alignment import AlignmentResult

#: A candidate's scale may differ from :func:`size_ratio` by at most this factor.
MAX_SCALE_RATIO = 1.6


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) a third of the area of the triangles (F, 3) around each vertex of (V, 3)."""
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    np.add.at(out, np.asarray(faces).ravel(), np.repeat(area / 3, 3))
    return out


def main_spread(points: np.ndarray, weights: np.ndarray | None = None) -> float:
    """The (weighted) standard deviation of ``points`` (N, 3) along their direction of largest variance."""
    p = np.asarray(points, dtype=np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    centred = p - w @ p
    return float(np.sqrt(max(np.linalg.eigvalsh((centred * w[:, None]).T @ centred)[-1], 0.0)))


def size_ratio(query: np.ndarray, exemplar: np.ndarray, exemplar_weights: np.ndarray | None = None) -> float:
    """The scale that makes ``query`` (N, 3) as long as ``exemplar`` (V, 3) (``exemplar_weights``
    (V,): its vertex areas)."""
    return main_spread(exemplar, exemplar_weights) / max(main_spread(query), 1e-12)


def choose(query: np.ndarray, exemplar: np.ndarray, exemplar_weights: np.ndarray | None,
           candidates: Sequence[AlignmentResult]) -> AlignmentResult:
    """Of ``candidates`` (alignments of ``query`` on ``exemplar`` found without part centres), the
    best fitting whose scale is within :data:`MAX_SCALE_RATIO` of :func:`size_ratio` (of all, if
    none is)."""
    ratio = size_ratio(query, exemplar, exemplar_weights)
    sized = [c for c in candidates if abs(np.log(c.transform.scale / ratio)) <= np.log(MAX_SCALE_RATIO)]
    return min(sized or candidates, key=lambda c: c.chamfer)
