"""Point-cloud geometry of the perception stage: pure numpy/scipy functions (back-projection and
rigid transforms are ``shared.scene``'s)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def plane_to_world(plane_camera: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """A plane ``[a, b, c, d]`` (a x + b y + c z + d = 0) in the camera frame -> the world frame."""
    n_world = T_world_camera[:3, :3] @ plane_camera[:3]
    d_world = plane_camera[3] - n_world @ T_world_camera[:3, 3]
    return np.append(n_world, d_world)


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N,) int64 key of each point's voxel of edge ``voxel_m``."""
    q = np.floor((points - points.min(axis=0)) / voxel_m).astype(np.int64)
    dims = q.max(axis=0) + 1
    return (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]


def _voxel_representatives(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Index of the point nearest its voxel's mean, one per occupied voxel (sorted)."""
    _, inverse, counts = np.unique(voxel_keys(points, voxel_m), return_inverse=True, return_counts=True)
    means = np.stack([np.bincount(inverse, weights=points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    dist = np.linalg.norm(points - means[inverse], axis=1)
    order = np.lexsort((dist, inverse))
    first = np.ones(len(order), dtype=bool)
    first[1:] = inverse[order][1:] != inverse[order][:-1]
    return np.sort(order[first])


def downsample_indices(points: np.ndarray, max_points: int, *, seed: int = 0) -> np.ndarray:
    """Indices (M,) of at most ``max_points`` of ``points`` (N, 3), spread evenly in space.

    A voxel grid whose edge is tuned (a few secant steps, assuming a surface: count ~ 1/edge^2)
    so that about ``max_points`` voxels are occupied keeps one point per voxel; a seeded random
    subset trims any excess. Points are kept, not averaged, so their pixels and colours stay exact.
    """
    n = len(points)
    if n <= max_points:
        return np.arange(n)
    voxel_m = (float(np.ptp(points, axis=0).max()) or 1e-3) / np.sqrt(max_points)
    under: np.ndarray | None = None  # the largest selection within the bound
    over: np.ndarray | None = None  # the smallest selection above it
    for _ in range(6):
        kept = _voxel_representatives(points, voxel_m)
        if len(kept) <= max_points:
            if under is None or len(kept) > len(under):
                under = kept
            if len(kept) >= 0.9 * max_points:
                break
        elif over is None or len(kept) < len(over):
            over = kept
        voxel_m *= float(np.sqrt(len(kept) / (0.95 * max_points)))
    if under is not None and (over is None or len(under) >= 0.9 * max_points):
        return under
    assert over is not None  # every step sets one of the two
    return np.sort(np.random.default_rng(seed).choice(over, max_points, replace=False))


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of ``points`` (N, 3): ``(centroid (3,), axes (3, 3) rows by decreasing variance,
    variances (3,))``. Each axis's sign makes its largest-magnitude component positive;
    the third is the cross product of the first two (right-handed)."""
    p = points.astype(np.float64)
    centroid = p.mean(axis=0)
    variances, vectors = np.linalg.eigh(np.cov((p - centroid).T))
    order = np.argsort(variances)[::-1]
    return centroid, _sign_axes(vectors[:, order].T), variances[order]


def _sign_axes(axes: np.ndarray) -> np.ndarray:
    """Make each of the first two rows' largest-magnitude component positive; the third row is
    their cross product (right-handed)."""
    axes = np.array(axes, dtype=np.float64)
    for i in range(2):
        if axes[i, np.argmax(np.abs(axes[i]))] < 0:
            axes[i] = -axes[i]
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def resting_axes(points: np.ndarray, up: np.ndarray, offset_m: float, quantile: float = 0.02,
                 upright: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes of an object resting on the table ``up · p = offset_m`` (``up`` (3,) unit, toward the
    camera): ``(centroid (3,), axes (3, 3), variances (3,))`` as :func:`principal_axes`.

    Its parts spread either along the table or up from it. The principal direction of its footprint
    (the points projected onto the table, 2-D PCA) is the first axis, the table normal the third;
    where the object stands taller above the table than its footprint is long (robust extents,
    ``quantile`` to ``1 - quantile``), the table normal is the first axis and the footprint's
    direction the second. A 3-D PCA would tilt the axis of an upright mug toward the camera's
    side of it, by the part of it the camera sees, and slice handle and body together.
    ``upright`` True / False forces the table normal to be the first axis or not."""
    p = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    centroid = p.mean(axis=0)
    height = p @ up - offset_m
    flat = p - np.outer(p @ up, up)
    variances, vectors = np.linalg.eigh(np.cov((flat - flat.mean(axis=0)).T))
    along = vectors[:, np.argmax(variances)]
    along = along - (along @ up) * up
    along /= np.linalg.norm(along)
    s = flat @ along
    length = float(np.quantile(s, 1 - quantile) - np.quantile(s, quantile))
    tall = float(np.quantile(height, 1 - quantile)) > length if upright is None else upright
    axes = _sign_axes(np.stack([up, along, np.cross(up, along)]) if tall
                      else np.stack([along, np.cross(up, along), up]))
    return centroid, axes, np.var((p - centroid) @ axes.T, axis=0)


def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals (N, 3) float32 of ``points`` (N, 3) from PCA of their ``k`` nearest neighbours,
    each flipped to face ``viewpoint`` (3,) (the camera centre, same frame)."""
    p = points.astype(np.float64)
    k = min(k, len(p))
    _, nbr = cKDTree(p).query(p, k=k)
    nbr = nbr.reshape(len(p), k)
    local = p[nbr]
    local -= local.mean(axis=1, keepdims=True)
    cov = local.transpose(0, 2, 1) @ local
    _, vectors = np.linalg.eigh(cov)
    normals = vectors[:, :, 0]
    flip = np.einsum("ni,ni->n", normals, viewpoint - p) < 0
    normals[flip] = -normals[flip]
    return normals.astype(np.float32)
