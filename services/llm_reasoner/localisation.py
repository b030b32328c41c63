"""Part localisation from the regions' geometry: shape features, priors, chain segmentation.

Perception cuts the object into coarse regions along its principal axis. A tool's parts follow each
other along that axis (handle then head), so naming the regions is a segmentation of the ordered
regions into contiguous runs, one per part, in the table's part order or its reverse (the axis
sign is arbitrary). Each segmentation is scored by the per-part shape priors; the best one gives
the labels and the max-marginals give each region's confidence. Pure functions on numbers.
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
    length_frac: np.ndarray  #: (n,) each region's share of the covered axial length

    def feature(self, name: str) -> np.ndarray:
        return getattr(self, name)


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
    total = length.sum()
    return RegionFeatures(
        order=order,
        width_rel=size / size.max() if size.max() > 0 else np.ones_like(size),
        flatness=np.divide(small, size, out=np.ones_like(size), where=size > 0),
        width_to_length=size / object_length_m,
        off_axis_rel=np.array([r.off_axis_m for r in rs]) / object_length_m,
        length_frac=length / total if total > 0 else np.full(len(rs), 1.0 / len(rs)),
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


def _compositions(n: int, k: int):
    """All ways to split ``n`` ordered items into ``k`` runs of length >= 0 (as run lengths)."""
    for cuts in itertools.combinations_with_replacement(range(n + 1), k - 1):
        bounds = (0, *cuts, n)
        yield [bounds[j + 1] - bounds[j] for j in range(k)]


@dataclass(frozen=True)
class Segmentation:
    """Best labelling of the sorted regions: part index and confidence per region, and the fit."""

    labels: np.ndarray  #: (n,) int, index into the part list, regions sorted along the axis
    confidence: np.ndarray  #: (n,) float in [0, 1]
    score: float  #: total log-likelihood of the best segmentation (<= 0)


def segment_regions(features: RegionFeatures, priors: Sequence[dict[str, Range]], *,
                    ordered: bool = True) -> Segmentation:
    """Split the sorted regions into contiguous runs, one per part.

    ``ordered``: the parts follow each other in the given order (either direction along the axis);
    otherwise every order is tried (up to :data:`MAX_PERMUTED_PARTS` parts).
    """
    n, k = len(features.order), len(priors)
    if k == 0:
        raise ValueError("at least one part is needed")
    ll = region_log_likelihood(features, priors)
    cum_ll = np.vstack([np.zeros((1, k)), np.cumsum(ll, axis=0)])
    cum_len = np.concatenate([[0.0], np.cumsum(features.length_frac)])
    base = list(range(k))
    orders = ([base, base[::-1]] if ordered or k > MAX_PERMUTED_PARTS
              else [list(p) for p in itertools.permutations(base)])
    max_marginal = np.full((n, k), -np.inf)
    best_score, best_labels = -np.inf, np.zeros(n, dtype=int)
    for perm in orders:
        for counts in _compositions(n, k):
            score, start, spans = 0.0, 0, []
            for part, count in zip(perm, counts, strict=True):
                if count == 0:
                    score -= MISSING_PART_COST
                    continue
                end = start + count
                score += cum_ll[end, part] - cum_ll[start, part]
                lo_hi = priors[part].get("length_frac")
                if lo_hi is not None:
                    score += float(range_log_likelihood(cum_len[end] - cum_len[start], *lo_hi))
                spans.append((start, end, part))
                start = end
            for s, e, part in spans:
                np.maximum(max_marginal[s:e, part], score, out=max_marginal[s:e, part])
            if score > best_score:
                best_score = score
                best_labels = np.concatenate([np.full(e - s, part) for s, e, part in spans])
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
