"""Part localisation from the regions' geometry: shape features, priors, chain segmentation.

Perception cuts the object into coarse regions along its principal axis. A tool's parts follow each
other along that axis (handle then head), so naming the regions is a segmentation of the ordered
regions into contiguous runs, one per part, in the table's part order or its reverse (the axis
sign is arbitrary). A max-product dynamic programme over the runs scores segmentations by the
per-part shape priors; the best one gives the labels and the max-marginals give each region's
confidence. A region perception found on the side of the body (``Region.side``: a mug's handle)
is not in the chain: it sticks out of the slabs beside it, so it is another part than theirs, the
one among the others its shape fits best. Pure functions on numbers.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared.wire.common import Region

Range = tuple[float, float]
#: Softness of a prior range: a feature this far outside the range costs 1 in log-likelihood.
RANGE_SCALE = 0.08
#: Log-likelihood cost of a part that gets no region (a partial view may miss it).
MISSING_PART_COST = 2.0
#: Unordered part lists longer than this are tried in the given order only (k! orders otherwise).
MAX_PERMUTED_PARTS = 4


@dataclass(frozen=True)
class RegionFeatures:
    """Scale-free shape features of ``n`` regions sorted along the axis; all arrays (n,)."""

    order: np.ndarray  #: (n,) int, position in the request's region list, sorted along the axis
    width_rel: np.ndarray
    flatness: np.ndarray
    width_to_length: np.ndarray
    off_axis_rel: np.ndarray
    length_frac: np.ndarray  #: (n,) each region's share of the slabs' axial length
    side: np.ndarray  #: (n,) bool, a part on the side of the body, not a slab of the chain
    axial: np.ndarray  #: (n, 2) start and end along the axis (metres)

    def feature(self, name: str) -> np.ndarray:
        return getattr(self, name)

    def take(self, rows: np.ndarray) -> RegionFeatures:
        """The features of the sorted regions ``rows`` (their length shares renormalised)."""
        length = np.abs(self.axial[rows, 1] - self.axial[rows, 0])
        total = length.sum()
        return RegionFeatures(
            order=self.order[rows], width_rel=self.width_rel[rows], flatness=self.flatness[rows],
            width_to_length=self.width_to_length[rows], off_axis_rel=self.off_axis_rel[rows],
            length_frac=length / total if total > 0 else np.full(len(rows), 1.0 / max(len(rows), 1)),
            side=self.side[rows], axial=self.axial[rows])


def region_features(regions: Sequence[Region], object_length_m: float) -> RegionFeatures:
    """Features of ``regions`` (any order; sorted by axial centre here)."""
    centre = np.array([(r.axial_start_m + r.axial_end_m) / 2 for r in regions])
    order = np.argsort(centre, kind="stable")
    rs = [regions[i] for i in order]
    width = np.array([r.width_m for r in rs])
    thick = np.array([r.thickness_m for r in rs])
    size = np.maximum(width, thick)
    small = np.minimum(width, thick)
    length = np.array([abs(r.axial_end_m - r.axial_start_m) for r in rs])
    side = np.array([r.side for r in rs], dtype=bool)
    total = length[~side].sum()
    return RegionFeatures(
        order=order,
        width_rel=size / size.max() if size.max() > 0 else np.ones_like(size),
        flatness=np.divide(small, size, out=np.ones_like(size), where=size > 0),
        width_to_length=size / object_length_m,
        off_axis_rel=np.array([r.off_axis_m for r in rs]) / object_length_m,
        length_frac=length / total if total > 0 else np.full(len(rs), 1.0 / len(rs)),
        side=side,
        axial=np.array([[r.axial_start_m, r.axial_end_m] for r in rs], dtype=float).reshape(-1, 2),
    )


def range_log_likelihood(x: np.ndarray | float, lo: float, hi: float, scale: float = RANGE_SCALE) -> np.ndarray:
    """0 inside ``[lo, hi]``, ``-(distance / scale)^2`` outside."""
    x = np.asarray(x, dtype=float)
    d = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)
    return -((d / scale) ** 2)


def region_log_likelihood(features: RegionFeatures, priors: Sequence[dict[str, Range]]) -> np.ndarray:
    """(n, k) log-likelihood of each region under each part's region-level priors."""
    n = len(features.order)
    ll = np.zeros((n, len(priors)))
    for j, prior in enumerate(priors):
        for name, (lo, hi) in prior.items():
            if name != "length_frac":
                ll[:, j] += range_log_likelihood(features.feature(name), lo, hi)
    return ll


@dataclass(frozen=True)
class Segmentation:
    """Best labelling of the sorted regions: part index and confidence per region, and the fit."""

    labels: np.ndarray  #: (n,) int, index into the part list, regions sorted along the axis
    confidence: np.ndarray  #: (n,) float in [0, 1]
    score: float  #: total log-likelihood of the best segmentation (<= 0)


def _run_scores(features: RegionFeatures, ll: np.ndarray, priors: Sequence[dict[str, Range]]) -> np.ndarray:
    """(k, n + 1, n + 1) score of part ``j`` covering the sorted regions ``[s, e)``: region
    log-likelihoods plus the part's length prior; ``s == e`` (part absent) costs
    :data:`MISSING_PART_COST`; ``e < s`` is impossible (-inf)."""
    n, k = ll.shape
    cum_ll = np.vstack([np.zeros((1, k)), np.cumsum(ll, axis=0)])
    cum_len = np.concatenate([[0.0], np.cumsum(features.length_frac)])
    span = cum_len[None, :] - cum_len[:, None]  # [s, e]
    upper = np.triu(np.ones((n + 1, n + 1), dtype=bool), k=1)
    runs = np.full((k, n + 1, n + 1), -np.inf)
    for j, prior in enumerate(priors):
        score = cum_ll[None, :, j] - cum_ll[:, None, j]
        if "length_frac" in prior:
            score = score + range_log_likelihood(span, *prior["length_frac"])
        runs[j][upper] = score[upper]
        np.fill_diagonal(runs[j], -MISSING_PART_COST)
    return runs


def _segment_chain(runs: np.ndarray, perm: Sequence[int]) -> tuple[float, np.ndarray, np.ndarray]:
    """Max-product dynamic programme over contiguous runs in the order ``perm``.

    Returns the best score, the best labels (n,) and the max-marginals (n, k): the best score of
    any segmentation that gives region ``r`` part ``p``.
    """
    k, m, _ = runs.shape
    n = m - 1
    forward = np.full((k + 1, m), -np.inf)
    forward[0, 0] = 0.0
    back = np.zeros((k + 1, m), dtype=int)
    for j, part in enumerate(perm):
        total = forward[j][:, None] + runs[part]
        back[j + 1] = np.argmax(total, axis=0)
        forward[j + 1] = total[back[j + 1], np.arange(m)]
    backward = np.full((k + 1, m), -np.inf)
    backward[k, n] = 0.0
    for j in range(k - 1, -1, -1):
        backward[j] = np.max(runs[perm[j]] + backward[j + 1][None, :], axis=1)
    marginal = np.full((n, k), -np.inf)
    for j, part in enumerate(perm):
        through = forward[j][:, None] + runs[part] + backward[j + 1][None, :]  # [s, e]
        best_from = np.maximum.accumulate(through, axis=0)  # max over s' <= s
        best_span = np.maximum.accumulate(best_from[:, ::-1], axis=1)[:, ::-1]  # max over e' >= e
        marginal[:, part] = best_span[np.arange(n), np.arange(1, n + 1)]  # s <= r < e
    labels = np.zeros(n, dtype=int)
    e = n
    for j in range(k, 0, -1):
        s = back[j, e]
        labels[s:e] = perm[j - 1]
        e = s
    return float(forward[k, n]), labels, marginal


def segment_regions(features: RegionFeatures, priors: Sequence[dict[str, Range]], *,
                    ordered: bool = True) -> Segmentation:
    """Split the sorted regions into contiguous runs, one per part (a part may get none), and name
    the side regions (:func:`label_side_regions`).

    ``ordered``: the parts follow each other in the given order (either direction along the axis);
    otherwise every order is tried (up to :data:`MAX_PERMUTED_PARTS` parts).
    """
    if len(priors) == 0:
        raise ValueError("at least one part is needed")
    chain = np.flatnonzero(~features.side)
    if len(chain) == 0 or len(chain) == len(features.order):
        return _segment_chain_regions(features, priors, ordered)
    along = _segment_chain_regions(features.take(chain), priors, ordered)
    sides = np.flatnonzero(features.side)
    side_labels, side_confidence, side_score = label_side_regions(features, chain, along.labels, along.confidence,
                                                                    sides, priors)
    labels = np.zeros(len(features.order), dtype=int)
    confidence = np.zeros(len(features.order))
    labels[chain], confidence[chain] = along.labels, along.confidence
    labels[sides], confidence[sides] = side_labels, side_confidence
    return Segmentation(labels, confidence, along.score + side_score)


def label_side_regions(features: RegionFeatures, chain: np.ndarray, chain_labels: np.ndarray,
                       chain_confidence: np.ndarray, sides: np.ndarray, priors: Sequence[dict[str, Range]]
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """Parts of the side regions ``sides`` (rows of the sorted ``features``): each sticks out of the
    chain regions it lies beside along the axis (``chain`` rows labelled ``chain_labels``), so it is
    another part than theirs (the part of most of their length), the one whose region-level priors
    it fits best. The priors describe slabs, so they only rank the candidates: the confidence is
    the best candidate's posterior among them times the mean confidence of the chain regions
    beside it (``chain_confidence``, the evidence that they are the part it sticks out of).
    Returns labels (S,), confidences (S,) and the summed log-likelihood."""
    ll = region_log_likelihood(features, priors)
    labels, confidence, score = np.zeros(len(sides), dtype=int), np.zeros(len(sides)), 0.0
    for i, s in enumerate(sides):
        start, end = np.sort(features.axial[s])
        lo, hi = np.sort(features.axial[chain], axis=1).T
        overlap = np.clip(np.minimum(hi, end) - np.maximum(lo, start), 0.0, None)
        if not overlap.any():  # beside nothing: the nearest chain region along the axis
            overlap = -np.abs((lo + hi) / 2 - (start + end) / 2)
            overlap = (overlap == overlap.max()).astype(float)
        beside = np.bincount(chain_labels, weights=overlap, minlength=len(priors))
        others = [j for j in range(len(priors)) if j != int(np.argmax(beside))] or list(range(len(priors)))
        scores = ll[s, others]
        best = int(np.argmax(scores))
        posterior = np.exp(scores - scores.max())
        labels[i] = others[best]
        confidence[i] = float(posterior[best] / posterior.sum() * np.average(chain_confidence, weights=overlap))
        score += float(scores[best])
    return labels, confidence, score


def _segment_chain_regions(features: RegionFeatures, priors: Sequence[dict[str, Range]],
                           ordered: bool) -> Segmentation:
    """The chain segmentation of every region of ``features`` (see :func:`segment_regions`)."""
    n, k = len(features.order), len(priors)
    runs = _run_scores(features, region_log_likelihood(features, priors), priors)
    base = list(range(k))
    orders = ([base, base[::-1]] if ordered or k > MAX_PERMUTED_PARTS
              else [list(p) for p in itertools.permutations(base)])
    max_marginal = np.full((n, k), -np.inf)
    best_score, best_labels = -np.inf, np.zeros(n, dtype=int)
    for perm in orders:
        score, labels, marginal = _segment_chain(runs, perm)
        np.maximum(max_marginal, marginal, out=max_marginal)
        if score > best_score:
            best_score, best_labels = score, labels
    shifted = np.exp(max_marginal - max_marginal.max(axis=1, keepdims=True))
    posterior = shifted / shifted.sum(axis=1, keepdims=True)
    fit = float(np.exp(best_score / n))
    confidence = posterior[np.arange(n), best_labels] * fit
    return Segmentation(best_labels, np.clip(confidence, 0.0, 1.0), float(best_score))


def region_summary(region: Region) -> dict[str, float | int | str]:
    """The descriptors of one region an LLM sees and the audit log keeps (no arrays, no image)."""
    return {"index": region.index, "axial_start_m": round(region.axial_start_m, 4),
            "axial_end_m": round(region.axial_end_m, 4), "width_m": round(region.width_m, 4),
            "thickness_m": round(region.thickness_m, 4), "off_axis_m": round(region.off_axis_m, 4),
            "point_fraction": round(region.point_fraction, 4), "points": len(region.point_indices),
            "description": region.description}


def part_centres(regions: Sequence[Region], labels: dict[int, str]) -> dict[str, np.ndarray]:
    """part -> (3,) world centre: the mean of its regions' centres weighted by point count.

    ``labels`` maps region index -> part; ``"unknown"`` is skipped. Regions without point indices
    weigh by ``point_fraction`` (or 1 where that is 0 too).
    """
    groups: dict[str, list[tuple[np.ndarray, float]]] = {}
    for r in regions:
        part = labels.get(r.index)
        if part is None or part == "unknown":
            continue
        weight = float(len(r.point_indices)) or r.point_fraction or 1.0
        groups.setdefault(part, []).append((np.asarray(r.centre_world, dtype=np.float64), weight))
    return {part: np.average(np.stack([c for c, _ in items]), axis=0, weights=[w for _, w in items])
            for part, items in groups.items()}
