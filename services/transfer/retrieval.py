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
The nearest view also says which end of the query is which end of the exemplar (its profiles of
widths and thicknesses read the same way round or reversed) and, from its part labels slice by
slice, where on the query each of the exemplar's parts would lie: :func:`part_centres`, the
anchors the transfer aligns on for an object the reasoner cannot localise parts of.
Why these and not the network's pooled descriptors: they need no training and are measured with
``aft-handover eval retrieval`` (top-1 class accuracy on held-out shapes and the real scans).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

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
    """``extents`` (3,) log metres, ``d2`` (D2_BINS,) sums to 1, ``profile`` (PROFILE_BINS,) over length;
    the slicing: ``centre`` (3,), unit ``axis`` (3,), ``start`` and ``length`` (m) along it; for a
    labelled view, ``parts`` (PROFILE_BINS, P): each part's share of the points of each slice;
    ``thickness`` (PROFILE_BINS,): each slice's spread along the least principal axis, over the
    length (a knife's flat blade from its rounder handle, where their widths agree)."""

    extents: np.ndarray
    d2: np.ndarray
    profile: np.ndarray
    centre: np.ndarray | None = None
    axis: np.ndarray | None = None
    start: float = 0.0
    length: float = 1.0
    parts: np.ndarray | None = None
    thickness: np.ndarray | None = None

    def slices(self, points: np.ndarray) -> np.ndarray:
        """(N,) int: the profile slice of each of ``points`` (N, 3) (the signature's own slicing)."""
        assert self.centre is not None and self.axis is not None
        along = (np.asarray(points, dtype=np.float64) - self.centre) @ self.axis
        return np.clip(((along - self.start) / self.length * PROFILE_BINS).astype(int), 0, PROFILE_BINS - 1)


def signature(points: np.ndarray, rng: np.random.Generator | None = None,
              labels: np.ndarray | None = None, n_parts: int = 0) -> ShapeSignature:
    """The signature of a cloud (N, 3), metres; deterministic for a given ``rng`` (default seed 0);
    with ``labels`` (N,) in ``range(n_parts)``, the parts' shares of each slice too."""
    rng = rng or np.random.default_rng(0)
    p = np.asarray(points, dtype=np.float64)
    if len(p) > MAX_POINTS:
        keep = rng.choice(len(p), MAX_POINTS, replace=False)
        p, labels = p[keep], None if labels is None else np.asarray(labels)[keep]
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
    across = centred @ vt[2]
    profile, thickness = np.zeros(PROFILE_BINS), np.zeros(PROFILE_BINS)
    for b in range(PROFILE_BINS):
        sel = bins == b
        profile[b] = np.sqrt(np.mean(radial[sel] ** 2)) / length if sel.any() else 0.0
        thickness[b] = float(np.std(across[sel])) / length if sel.any() else 0.0
    parts = None
    if labels is not None and n_parts > 0:
        parts = np.zeros((PROFILE_BINS, n_parts))
        np.add.at(parts, (bins, np.asarray(labels, dtype=np.int64)), 1.0)
        parts /= np.maximum(parts.sum(axis=1, keepdims=True), 1.0)
    return ShapeSignature(extents, d2, profile, p.mean(axis=0), axis, float(along.min()), length, parts, thickness)


def profile_distances(a: ShapeSignature, b: ShapeSignature) -> tuple[float, float]:
    """L1 distances of the two profiles read the same way round and with ``b``'s reversed."""
    return float(np.abs(a.profile - b.profile).sum()), float(np.abs(a.profile - b.profile[::-1]).sum())


def end_distances(a: ShapeSignature, b: ShapeSignature) -> tuple[float, float]:
    """How well ``a`` reads as ``b`` the same way round and reversed: the L1 distances of the width
    profiles and of the thickness profiles (where both have them), summed."""
    forward, backward = profile_distances(a, b)
    if a.thickness is not None and b.thickness is not None:
        forward += float(np.abs(a.thickness - b.thickness).sum())
        backward += float(np.abs(a.thickness - b.thickness[::-1]).sum())
    return forward, backward


def distance(a: ShapeSignature, b: ShapeSignature) -> float:
    """Weighted distance of two signatures (0 = identical); the profile is compared both ways round."""
    profile = min(profile_distances(a, b))
    return float(WEIGHTS["extents"] * np.abs(a.extents - b.extents).mean()
                 + WEIGHTS["d2"] * np.abs(a.d2 - b.d2).sum() + WEIGHTS["profile"] * profile)


def similarity(d: float) -> float:
    """A distance as a similarity in (0, 1]."""
    return float(np.exp(-d))


def view_signatures(vertices: np.ndarray, faces: np.ndarray, n_views: int = N_VIEWS, seed: int = 0,
                    part_labels: np.ndarray | None = None, n_parts: int = 0) -> list[ShapeSignature]:
    """Signatures of ``n_views`` ray-cast partial views of a mesh (V, 3), (F, 3), metres; with the
    mesh's ``part_labels`` (V,) in ``range(n_parts)``, each view's parts by slice."""
    from services.transfer.partial_views import render_partial
    from services.transfer.training import LabelledShape

    labels = np.zeros(len(vertices), np.int64) if part_labels is None else np.asarray(part_labels, np.int64)
    shape = LabelledShape("view", "", np.asarray(vertices, np.float64), np.asarray(faces, np.int64), labels, ["all"])
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_views):
        points, nearest, _ = render_partial(shape, rng, n_points=MAX_POINTS)
        out.append(signature(points, rng, labels[nearest] if part_labels is not None else None, n_parts))
    return out


@dataclass(frozen=True)
class Retrieved:
    """One ranked library entry: ``similarity`` in (0, 1] of its best view, ``distance`` >= 0; the
    best view and whether its profile matched the query's reversed."""

    exemplar_id: str
    object_class: str
    similarity: float
    distance: float
    view: ShapeSignature | None = None
    reversed: bool = False
    #: The end reading is the library's (:func:`agree_on_ends`), not this view's alone.
    agreed: bool = False


#: The two readings of the profiles must differ by at least this (L1, over the length) for the best
#: view to say which end is which; a symmetric profile says nothing. Held out (procedural shapes of
#: seeds 8300-8302, not the library's nor ``eval toh``'s, 4 random views each, against their own
#: class's exemplar): 164 of 166 views put the exemplar's held part on the query's, 14 of 15 below a
#: margin of 0.05 (the knife's width profile alone is nearly symmetric; its thickness is not).
MIN_END_MARGIN = 0.01


def _point_shares(points: np.ndarray, query: ShapeSignature, entry: Retrieved) -> np.ndarray:
    """(N, P): each exemplar part's share of the slice of ``entry``'s labelled best view that each of
    the query's ``points`` (N, 3) falls in (the view's slices reversed where it reads reversed)."""
    assert entry.view is not None and entry.view.parts is not None
    shares = entry.view.parts[::-1] if entry.reversed else entry.view.parts
    return shares[query.slices(points)]


def held_part_indices(part_names: list[str] | tuple[str, ...], human_parts: list[str] | tuple[str, ...]) -> list[int]:
    """The indices into ``part_names`` of an exemplar's ``human_parts`` (its usual held parts), as
    :func:`held_end` and :func:`agree_on_ends` take them."""
    return [list(part_names).index(p) for p in human_parts]


def part_centres(points: np.ndarray, query: ShapeSignature, entry: Retrieved,
                 part_names: list[str] | tuple[str, ...]) -> dict[str, np.ndarray]:
    """Where on the query cloud (N, 3) each exemplar part would lie, read off ``entry``'s best view:
    each point weighted by the part's share of the view's slice it falls in (the view's slices
    reversed where its profile matched reversed); ``{}`` when the view has no part labels or its
    profile reads nearly as well either way round (:data:`MIN_END_MARGIN`)."""
    view = entry.view
    if view is None or view.parts is None:
        return {}
    forward, backward = end_distances(query, view)
    if abs(forward - backward) < MIN_END_MARGIN and not entry.agreed:
        return {}
    p = np.asarray(points, dtype=np.float64)
    w = _point_shares(p, query, entry)
    return {name: (w[:, k] @ p) / w[:, k].sum() for k, name in enumerate(part_names)
            if k < w.shape[1] and w[:, k].sum() > 0}


def held_end(points: np.ndarray, query: ShapeSignature, entry: Retrieved, held: list[int]) -> float:
    """+1 where ``entry``'s end reading puts its ``held`` parts (indices into its view's parts) toward
    the positive end of the query's axis, -1 toward the other, 0 where it cannot say (no labelled view,
    or the held parts fill every slice or none)."""
    if entry.view is None or entry.view.parts is None or not held:
        return 0.0
    p = np.asarray(points, dtype=np.float64)
    w = _point_shares(p, query, entry)[:, held].sum(axis=1)
    if w.sum() <= 0 or (1.0 - w).sum() <= 0:
        return 0.0
    assert query.centre is not None and query.axis is not None
    along = (p - query.centre) @ query.axis
    return float(np.sign((w @ along) / w.sum() - ((1.0 - w) @ along) / (1.0 - w).sum()))


def agree_on_ends(points: np.ndarray, query: ShapeSignature, ranked: list[Retrieved],
                  held_parts: dict[str, list[int]]) -> list[Retrieved]:
    """``ranked`` with one end reading for all: which end of the query (N, 3) a person holds. Where
    the best entry is clearly the best (:func:`clear_best`: probably the object's own class), its
    reading; else the entries' readings vote, each weighted by its similarity times its end margin
    (how much better its view reads one way round than the other). An entry that reads the other
    way is turned round, and every entry that voted gets part centres (:func:`part_centres`) even
    where its own margin is too small to say. ``held_parts``: each entry's usual held parts, as
    indices into its view's parts (an entry without them does not vote and is left as it is).

    Why: one view of an exemplar of *another* class reads the ends of an object nearly at chance.
    Held out (procedural shapes of seeds 8300-8302, neither the library's nor ``eval toh``'s, 3
    random views each, against the 8 most similar exemplars; ``aft-handover eval ends``): with the
    object's own class left out, 52 % of the most similar entries' own readings put its held part
    on the object's (56 % of all 985 readings), 68 % after the vote (68 % of all); with the own class
    in, the own class's reading is right on 99 % of 124 views alone and on 94 % after (the vote
    overrules it where another class is nearly as similar)."""
    sides = [held_end(points, query, r, held_parts.get(r.exemplar_id, [])) for r in ranked]
    if ranked and sides[0] != 0.0 and clear_best(ranked):
        vote = sides[0]
    else:
        weights = [r.similarity * abs(float(np.subtract(*end_distances(query, r.view)))) if r.view is not None
                   else 0.0 for r in ranked]
        vote = float(np.sign(sum(w * s for w, s in zip(weights, sides, strict=True))))
    if vote == 0.0:
        return ranked
    return [replace(r, reversed=r.reversed != (s == -vote), agreed=True) if s != 0.0 else r
            for r, s in zip(ranked, sides, strict=True)]


#: View signatures by mesh content hash.
_VIEWS: dict[str, list[ShapeSignature]] = {}


class ShapeIndex:
    """The library's view signatures; :meth:`rank` orders entries by similarity to a query cloud."""

    def __init__(self) -> None:
        self.views: dict[str, list[ShapeSignature]] = {}
        self.classes: dict[str, str] = {}

    def add(self, exemplar_id: str, object_class: str, vertices: np.ndarray, faces: np.ndarray,
            part_labels: np.ndarray | None = None, n_parts: int = 0) -> None:
        v, f = np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces, np.int64)
        labels = None if part_labels is None else np.ascontiguousarray(part_labels, np.int64)
        key = hashlib.sha1(v.tobytes() + f.tobytes() + (b"" if labels is None else labels.tobytes())).hexdigest()
        if key not in _VIEWS:  # the same mesh in several services of one process is rendered once
            _VIEWS[key] = view_signatures(v, f, part_labels=labels, n_parts=n_parts)
        self.views[exemplar_id] = _VIEWS[key]
        self.classes[exemplar_id] = object_class

    def rank(self, points: np.ndarray, exclude_classes: list[str] | tuple[str, ...] = (),
             query: ShapeSignature | None = None) -> list[Retrieved]:
        """Entries (not of ``exclude_classes``) best first for a query cloud (N, 3), metres
        (``query``: its signature, if already computed)."""
        query = query or signature(points)
        drop = {c.lower() for c in exclude_classes}
        out = []
        for ex_id, views in self.views.items():
            if self.classes[ex_id].lower() in drop:
                continue
            d, view = min(((distance(query, v), v) for v in views), key=lambda dv: dv[0])
            forward, backward = end_distances(query, view)
            out.append(Retrieved(ex_id, self.classes[ex_id], similarity(d), d, view, backward < forward))
        return sorted(out, key=lambda r: r.distance)


def class_margin(ranked: list[Retrieved]) -> float:
    """In [0.5, 1]: how clearly the best entry's class beats the runner-up of another class (1: that
    runner-up's distance is at least 1.5 times the best's, or there is none)."""
    best = ranked[0]
    other = next((r for r in ranked[1:] if r.object_class != best.object_class), None)
    return 1.0 if other is None else min(1.0, (other.distance - best.distance) / max(best.distance, 1e-6) + 0.5)


def clear_best(ranked: list[Retrieved]) -> bool:
    """Whether the best entry's class is not in doubt (:func:`class_margin` undiscounted)."""
    return bool(ranked) and class_margin(ranked) >= 1.0


def confidence(ranked: list[Retrieved]) -> float:
    """How sure the retrieval is, in [0, 1]: the best similarity, discounted when the runner-up of
    another class is nearly as similar (an ambiguous shape)."""
    return ranked[0].similarity * class_margin(ranked) if ranked else 0.0

