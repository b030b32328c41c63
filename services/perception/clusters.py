"""Euclidean clusters of a cloud: connected components of its occupied voxels (26-neighbourhood)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

#: Largest dense voxel grid built at once; coarser voxels beyond it.
MAX_GRID_CELLS = 8_000_000


def label_clusters(points: np.ndarray, voxel_m: float = 0.01, min_points: int = 1) -> np.ndarray:
    """(N,) int64 cluster label of each of ``points`` (N, 3): ``0`` the largest cluster, ``1`` the
    next ...; ``-1`` for clusters of fewer than ``min_points`` points.

    Two points share a cluster when a chain of occupied voxels of edge ``voxel_m`` (touching by a
    face, edge or corner) joins them, so gaps wider than about one voxel separate clusters.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    span = np.ptp(points, axis=0).astype(np.float64)
    cells = float(np.prod(span / voxel_m + 1))
    if cells > MAX_GRID_CELLS:
        voxel_m *= (cells / MAX_GRID_CELLS) ** (1 / 3)
    q = np.floor((points - points.min(axis=0)) / voxel_m).astype(np.int64)
    grid = np.zeros(q.max(axis=0) + 1, dtype=bool)
    grid[q[:, 0], q[:, 1], q[:, 2]] = True
    components, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    raw = components[q[:, 0], q[:, 1], q[:, 2]]
    sizes = np.bincount(raw)
    sizes[0] = 0
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[raw]
    labels[sizes[raw] < min_points] = -1
    return labels.astype(np.int64)
