"""Exemplar retrieval by shape: which library object does an observed partial cloud look like?

For objects the reasoner does not know (issue 15 item 1). The signature is a measured, cheap shape
descriptor of one partial view, compared partial with partial:

* ``extents``: log standard deviations (m) along the three principal axes, largest first (size and
  proportions; clouds are metric, so a pan is not a spoon);
* ``d2``: the D2 shape distribution (Osada et al. 2002), a histogram of pairwise point distances over
  the cloud's largest distance;
* ``profile``: the width profile, RMS distance from the principal axis in slices along it, over the
  length (read from either end, so the PCA sign does not matter).

Each exemplar mesh is ray-cast from :data:`N_VIEWS` viewpoints (offline, at service start); the
query's distance to an exemplar is its distance to the nearest view; similarity = ``exp(-d)``.
Why these and not the network's pooled descriptors: they need no training and are measured with
``aft-handover eval retrieval`` (top-1 class accuracy on held-out shapes and the real scans).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

#: Ray-cast views per exemplar.
N_VIEWS = 24
#: Points of a cloud the extents and the profile are computed on, and the D2 pairs are drawn from.
MAX_POINTS = 4000
D2_POINTS = 700
D2_BINS = 16
PROFILE_BINS = 10
#: Weights of the three parts of the distance (extents in log-metres, histograms in L1).
WEIGHTS = {"extents": 1.0, "d2": 2.0, "profile": 2.0}


@dataclass(frozen=True)
class ShapeSignature:
    """``extents`` (3,) log metres, ``d2`` (D2_BINS,) sums to 1, ``profile`` (PROFILE_BINS,) over length."""

    extents: np.ndarray
    d2: np.ndarray
    profile: np.ndarray


def signature(points: np.ndarray, rng: np.random.Generator | None = None) -> ShapeSignature:
    """The signature of a cloud (N, 3), metres; deterministic for a given ``rng`` (default seed 0)."""
    rng = rng or np.random.default_rng(0)
    p = np.asarray(points, dtype=np.float64)
    if len(p) > MAX_POINTS:
        p = p[rng.choice(len(p), MAX_POINTS, replace=False)]
    centred = p - p.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    std = s / np.sqrt(max(len(p), 1))
    extents = np.log(np.maximum(std, 1e-4))
    sub = p[rng.choice(len(p), D2_POINTS, replace=False)] if len(p) > D2_POINTS else p
    d = np.linalg.norm(sub[:, None] - sub[None], axis=-1)[np.triu_indices(len(sub), 1)]
    d2 = np.histogram(d / max(float(d.max()), 1e-9), bins=D2_BINS, range=(0.0, 1.0))[0].astype(np.float64)
    d2 /= max(d2.sum(), 1.0)
    axis = vt[0]
    along = centred @ axis
    radial = np.linalg.norm(centred - np.outer(along, axis), axis=1)
    length = max(float(np.ptp(along)), 1e-9)
    bins = np.clip(((along - along.min()) / length * PROFILE_BINS).astype(int), 0, PROFILE_BINS - 1)
    profile = np.zeros(PROFILE_BINS)
    for b in range(PROFILE_BINS):
        sel = bins == b
        profile[b] = np.sqrt(np.mean(radial[sel] ** 2)) / length if sel.any() else 0.0
    return ShapeSignature(extents, d2, profile)


def distance(a: ShapeSignature, b: ShapeSignature) -> float:
    """Weighted distance of two signatures (0 = identical); the profile is compared both ways round."""
    profile = min(np.abs(a.profile - b.profile).sum(), np.abs(a.profile - b.profile[::-1]).sum())
    return float(WEIGHTS["extents"] * np.abs(a.extents - b.extents).mean()
                 + WEIGHTS["d2"] * np.abs(a.d2 - b.d2).sum() + WEIGHTS["profile"] * profile)


def similarity(d: float) -> float:
    """A distance as a similarity in (0, 1]."""
    return float(np.exp(-d))


def view_signatures(vertices: np.ndarray, faces: np.ndarray, n_views: int = N_VIEWS,
                    seed: int = 0) -> list[ShapeSignature]:
    """Signatures of ``n_views`` ray-cast partial views of a mesh (V, 3), (F, 3), metres."""
    from services.transfer.partial_views import render_partial
    from services.transfer.training import LabelledShape

    shape = LabelledShape("view", "", np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                          np.zeros(len(vertices), np.int64), ["all"])
    rng = np.random.default_rng(seed)
    return [signature(render_partial(shape, rng, n_points=MAX_POINTS)[0], rng) for _ in range(n_views)]


@dataclass(frozen=True)
class Retrieved:
    """One ranked library entry: ``similarity`` in (0, 1] of its best view, ``distance`` >= 0."""

    exemplar_id: str
    object_class: str
    similarity: float
    distance: float


#: View signatures by mesh content hash.
_VIEWS: dict[str, list[ShapeSignature]] = {}


class ShapeIndex:
    """The library's view signatures; :meth:`rank` orders entries by similarity to a query cloud."""

    def __init__(self) -> None:
        self.views: dict[str, list[ShapeSignature]] = {}
        self.classes: dict[str, str] = {}

    def add(self, exemplar_id: str, object_class: str, vertices: np.ndarray, faces: np.ndarray) -> None:
        v, f = np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces, np.int64)
        key = hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()
        if key not in _VIEWS:  # the same mesh in several services of one process is rendered once
            _VIEWS[key] = view_signatures(v, f)
        self.views[exemplar_id] = _VIEWS[key]
        self.classes[exemplar_id] = object_class

    def rank(self, points: np.ndarray, exclude_classes: list[str] | tuple[str, ...] = ()) -> list[Retrieved]:
        """Entries (not of ``exclude_classes``) best first for a query cloud (N, 3), metres."""
        query = signature(points)
        drop = {c.lower() for c in exclude_classes}
        out = []
        for ex_id, views in self.views.items():
            if self.classes[ex_id].lower() in drop:
                continue
            d = min(distance(query, v) for v in views)
            out.append(Retrieved(ex_id, self.classes[ex_id], similarity(d), d))
        return sorted(out, key=lambda r: r.distance)


def confidence(ranked: list[Retrieved]) -> float:
    """How sure the retrieval is, in [0, 1]: the best similarity, discounted when the runner-up of
    another class is nearly as similar (an ambiguous shape)."""
    if not ranked:
        return 0.0
    best = ranked[0]
    other = next((r for r in ranked[1:] if r.object_class != best.object_class), None)
    margin = 1.0 if other is None else min(1.0, (other.distance - best.distance) / max(best.distance, 1e-6) + 0.5)
    return best.similarity * margin

