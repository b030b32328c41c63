"""Point-cloud helpers of the sampler: voxel downsampling, farthest-point sampling, per-segment
reductions, the piece of a candidate's points cut at a gap, a camera z-buffer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def voxel_downsample(points: np.ndarray, voxel_m: float,
                     normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean point (and renormalised mean normal) per occupied voxel.

    ``points`` (N, 3), ``normals`` (N, 3) or ``None`` -> (V, 3) float64 and (V, 3) or ``None``.
    """
    pts = np.asarray(points, dtype=float)
    if len(pts) == 0 or voxel_m <= 0:
        return pts, None if normals is None else np.asarray(normals, dtype=float)
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    out = segment_sums(inverse, pts, len(counts))
    out /= counts[:, None]
    if normals is None:
        return out, None
    nrm = segment_sums(inverse, np.asarray(normals, dtype=float), len(counts))
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    return out, nrm / np.maximum(length, 1e-12)


def segment_sums(segment: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n, C) sums of the rows of ``values`` (N, C) by their ``segment`` ids (N,) in [0, n), each in the
    order of the rows (as ``np.add.at`` adds them), a column at a time."""
    return np.stack([np.bincount(segment, values[:, k], n) for k in range(values.shape[1])], axis=1)


def farthest_point_sampling(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices (min(k, N),) of ``k`` points each farthest from those chosen before, from ``start``."""
    n = len(points)
    k = min(k, n)
    chosen = np.empty(k, dtype=np.int64)
    dist = np.full(n, np.inf)
    columns = [np.ascontiguousarray(points[:, j]) for j in range(points.shape[1])]
    idx = start
    for i in range(k):
        chosen[i] = idx
        # the squared distance summed over the axes in order, as np.sum(..., axis=1) sums them
        d2 = (columns[0] - columns[0][idx]) ** 2
        for c in columns[1:]:
            d2 += (c - c[idx]) ** 2
        np.minimum(dist, d2, out=dist)
        idx = int(np.argmax(dist))
    return chosen


def segment_reduce(ufunc: np.ufunc, values: np.ndarray, segment: np.ndarray, n: int, fill: float) -> np.ndarray:
    """(n,) per-segment ``ufunc.reduce`` of ``values`` grouped by the sorted ``segment`` ids; ``fill`` where empty."""
    out = np.full(n, fill)
    if len(values):
        starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
        out[segment[starts]] = ufunc.reduceat(values, starts)
    return out


def _lexsort_by_candidate(values: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``np.lexsort((values, e))`` for float ``values`` (M,) of candidates ``e`` (M,) >= 0, faster: an
    unstable sort of the values, then a stable sort of their candidates (16-bit keys: radix sort,
    where the ids fit). The same permutation where no candidate has two equal values (its order is
    then unique) and none is NaN; otherwise the stable sorts."""
    keys = e.astype(np.uint16) if len(e) and e.min() >= 0 and e.max() < 2**16 else e
    order = np.argsort(values)
    order = order[np.argsort(keys[order], kind="stable")]
    ranked, by = values[order], keys[order]
    if np.any((ranked[1:] == ranked[:-1]) & (by[1:] == by[:-1])) or np.isnan(values).any():
        order = np.argsort(values, kind="stable")
        order = order[np.argsort(keys[order], kind="stable")]
    return order


def piece_from_largest(e: np.ndarray, p: np.ndarray, values: np.ndarray, gap_m: float) -> tuple[np.ndarray, ...]:
    """Keep, per candidate ``e``, its points ``p`` from the largest of ``values`` down to the first gap
    wider than ``gap_m``. Returns (e, p, values) sorted by candidate, then by decreasing value."""
    order = _lexsort_by_candidate(-values, e)
    e, p, values = e[order], p[order], values[order]
    if len(e) == 0:
        return e, p, values
    cut = np.r_[False, (values[:-1] - values[1:] > gap_m) & (e[:-1] == e[1:])]
    gaps = np.cumsum(cut)
    first = np.r_[True, e[1:] != e[:-1]]
    keep = gaps == np.maximum.accumulate(np.where(first, gaps, 0))
    return e[keep], p[keep], values[keep]


def sort_by_candidate(e: np.ndarray, p: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, ...]:
    """(e, p, values) sorted by candidate ``e``, then by value (equal values in their given order)."""
    order = _lexsort_by_candidate(values, e)
    return e[order], p[order], values[order]


def piece_around_zero(e: np.ndarray, p: np.ndarray, values: np.ndarray, gap_m: float, *,
                      presorted: bool = False) -> tuple[np.ndarray, ...]:
    """Keep, per candidate ``e``, its points ``p`` of the run of ``values`` (no gap wider than ``gap_m``)
    that holds the value nearest 0 (of two as near, the first in value order). Returns (e, p, values)
    sorted by candidate then value; ``presorted``: they are already (:func:`sort_by_candidate`, or a
    subset of its output in its order)."""
    if not presorted:
        e, p, values = sort_by_candidate(e, p, values)
    if len(e) == 0:
        return e, p, values
    first = np.r_[True, e[1:] != e[:-1]]
    starts = np.flatnonzero(first)
    segment = np.cumsum(first) - 1
    run = np.cumsum(first | np.r_[True, values[1:] - values[:-1] > gap_m])
    size = np.abs(values)
    nearest = np.flatnonzero(size == np.fmin.reduceat(size, starts)[segment])
    leads = nearest[np.r_[True, segment[nearest][1:] != segment[nearest][:-1]]]
    run_of = run[starts]  # a segment of NaN only keeps its first run, as a sort puts NaN last
    run_of[segment[leads]] = run[leads]
    keep = run == run_of[segment]
    return e[keep], p[keep], values[keep]


@dataclass(frozen=True)
class ZBuffer:
    """A point-splat depth image of the observed points seen from the camera position.

    Pinhole along the axis camera -> cloud centroid; ``pixel`` is the pixel size in normalised
    image units; ``depth`` (H, W) the nearest axial depth per pixel (``inf`` = nothing observed).
    """

    camera: np.ndarray
    axes: np.ndarray  # (3, 3) rows u, v, optical axis
    origin: np.ndarray  # (2,) normalised image coordinates of pixel (0, 0)
    pixel: float
    depth: np.ndarray

    @classmethod
    def build(cls, points: np.ndarray, camera: np.ndarray, splat_m: float = 0.004,
              max_side: int = 1024) -> ZBuffer:
        """``points`` (N, 3) observed surface; each splats onto its 3 x 3 pixel neighbourhood."""
        camera = np.asarray(camera, dtype=float)
        axis = points.mean(axis=0) - camera
        axis /= max(np.linalg.norm(axis), 1e-12)
        helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(helper, axis)
        u /= np.linalg.norm(u)
        axes = np.stack([u, np.cross(axis, u), axis])
        rel = (points - camera) @ axes.T
        front = rel[:, 2] > 1e-6
        rel = rel[front]
        uv = rel[:, :2] / rel[:, 2:3]
        pixel = splat_m / max(float(np.median(rel[:, 2])) if len(rel) else 1.0, 1e-6)
        lo = uv.min(axis=0) - 2 * pixel if len(uv) else np.zeros(2)
        hi = uv.max(axis=0) + 2 * pixel if len(uv) else np.zeros(2)
        pixel = max(pixel, float(np.max(hi - lo)) / max_side)
        shape = np.maximum(np.ceil((hi - lo) / pixel).astype(int), 1)
        depth = np.full((shape[1], shape[0]), np.inf)
        ij = np.floor((uv - lo) / pixel).astype(int)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                col = np.clip(ij[:, 0] + di, 0, shape[0] - 1)
                row = np.clip(ij[:, 1] + dj, 0, shape[1] - 1)
                np.minimum.at(depth.ravel(), row * shape[0] + col, rel[:, 2])  # flat: ufunc.at's fast path
        return cls(camera, axes, lo, pixel, depth)

    def occluded(self, points: np.ndarray, tol_m: float) -> np.ndarray:
        """(..., 3) -> (...) bool: the point lies more than ``tol_m`` behind an observed surface."""
        rel = (points - self.camera) @ self.axes.T
        z = rel[..., 2]
        safe_z = np.where(z > 1e-6, z, 1.0)
        ij = np.floor((rel[..., :2] / safe_z[..., None] - self.origin) / self.pixel).astype(int)
        h, w = self.depth.shape
        inside = (z > 1e-6) & (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
        surface = self.depth[np.clip(ij[..., 1], 0, h - 1), np.clip(ij[..., 0], 0, w - 1)]
        return inside & (z > surface + tol_m)
