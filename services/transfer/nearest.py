"""Nearest exemplar vertices for the alignment search: an exact KD-tree and a cheaper voxel lookup.

:class:`ExactNearest` is Open3D's KD-tree (nanoflann): the same answers as
:class:`scipy.spatial.cKDTree`, measured about a third less CPU on the search's queries (12-15 k
points a few millimetres off a 2-3 k-vertex exemplar).

:class:`NearestGrid`: each cell of a regular grid around a point set stores the index of the point
nearest the cell's centre (exact, once per point set). A query point takes the best of the points
stored at the 8 cell centres around it, so its nearest neighbour is found by a gather and 8
distances instead of a tree search. The answer is the true nearest point or one at most a cell
diagonal (``sqrt(3) * cell_m``) farther; query points beyond the grid take the answer of the
nearest cell centres, and their distance is the exact distance to that answer.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.transfer.operators import save_npz_atomic

log = logging.getLogger(__name__)

#: Cells along the longest side of the point set's bounding box.
CELLS_ACROSS = 64
#: Padding around the bounding box on each side, as a fraction of its longest side: turned query
#: clouds of the search reach past the exemplar (a handle on the wrong side).
MARGIN = 0.25


class ExactNearest:
    """The exact nearest of ``points`` (V, 3) by Open3D's KD-tree (its threads: Open3D's setting)."""

    def __init__(self, points: np.ndarray) -> None:
        import open3d as o3d

        self._tensor = o3d.core.Tensor
        self._index = o3d.core.nns.NearestNeighborSearch(self._tensor(np.ascontiguousarray(points, dtype=np.float64)))
        if not self._index.knn_index():
            raise RuntimeError("Open3D could not build its KD-tree")

    def query(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(distance_m (N,), index (N,) int64)`` for ``q`` (N, 3), as :meth:`scipy.spatial.cKDTree.query`."""
        idx, d2 = self._index.knn_search(self._tensor(np.ascontiguousarray(q, dtype=np.float64)), 1)
        return np.sqrt(d2.numpy()[:, 0]), idx.numpy()[:, 0].astype(np.int64)


@dataclass(frozen=True)
class NearestGrid:
    """``nearest[i, j, k]``: index into ``points`` (V, 3) of the point nearest the centre
    ``origin_m + cell_m * (i, j, k)`` (the smallest unsigned type that holds ``V - 1``)."""

    points: np.ndarray
    origin_m: np.ndarray
    cell_m: float
    nearest: np.ndarray

    @classmethod
    def build(cls, points: np.ndarray, cells_across: int = CELLS_ACROSS, margin: float = MARGIN) -> NearestGrid:
        """The grid over ``points`` (V, 3): cell size = longest bounding-box side / ``cells_across``,
        the box padded by ``margin`` times that side."""
        p = np.asarray(points, dtype=np.float64)
        lo, hi = p.min(axis=0), p.max(axis=0)
        side_m = max(float((hi - lo).max()), 1e-9)
        cell_m = side_m / cells_across
        origin_m = lo - margin * side_m
        shape = np.maximum(np.ceil((hi - lo + 2 * margin * side_m) / cell_m).astype(int) + 1, 2)
        centres = origin_m + cell_m * np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"),
                                               axis=-1).reshape(-1, 3)
        _, idx = ExactNearest(p).query(centres)
        return cls(p, origin_m, cell_m, idx.astype(np.min_scalar_type(len(p) - 1)).reshape(tuple(shape)))

    def query(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(distance_m (N,), index (N,))`` of the nearest stored point to each of ``q`` (N, 3), in
        the form of :meth:`scipy.spatial.cKDTree.query`."""
        q = np.asarray(q, dtype=np.float64)
        shape = np.array(self.nearest.shape)
        strides = np.array([shape[1] * shape[2], shape[2], 1])
        low_corner = np.clip(((q - self.origin_m) / self.cell_m).astype(np.int64), 0, shape - 2) @ strides
        candidates = self.nearest.reshape(-1)[low_corner[:, None] + _CORNERS @ strides]  # (N, 8)
        offsets = self.points[candidates] - q[:, None, :]
        d2 = np.einsum("nkc,nkc->nk", offsets, offsets)
        best = d2.argmin(axis=1)
        rows = np.arange(len(q))
        return np.sqrt(d2[rows, best]), candidates[rows, best].astype(np.int64)


#: The 8 cell-index offsets of a grid cube's corners.
_CORNERS = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), axis=-1).reshape(8, 3)


def nearest_grid(points: np.ndarray, cache_dir: Path | None = None) -> NearestGrid:
    """:meth:`NearestGrid.build` of ``points`` (V, 3), stored as ``<cache_dir>/grid-<sha1>.npz`` and
    read back from there next time (the build takes 0.2-1 s on this machine's exemplars)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    path = None
    if cache_dir is not None:
        key = hashlib.sha1(f"grid{CELLS_ACROSS},{MARGIN}".encode() + str(p.shape).encode() + p.tobytes())
        path = Path(cache_dir) / f"grid-{key.hexdigest()}.npz"
        if path.exists():
            try:
                with np.load(path) as z:
                    return NearestGrid(p, z["origin_m"], float(z["cell_m"]), z["nearest"])
            except (OSError, ValueError, KeyError) as exc:
                log.warning("unreadable nearest grid %s (%s); rebuilding", path, exc)
    grid = NearestGrid.build(p)
    if path is not None:
        save_npz_atomic(path, {"origin_m": grid.origin_m, "cell_m": np.array(grid.cell_m), "nearest": grid.nearest})
    return grid
