"""The support plane (the table): RANSAC (open3d ``segment_plane``), least-squares refit, noise level."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

#: A plane whose world normal is farther than this from vertical is not a table.
MAX_TILT_DEG = 35.0


@dataclass(frozen=True)
class SupportPlane:
    """``plane`` (4,) ``[a, b, c, d]`` in the cloud's frame with a unit normal pointing to the camera
    side; ``inliers`` (N,) bool within the RANSAC distance; ``noise_m`` robust std of the inliers'
    residuals (the depth noise on the table)."""

    plane: np.ndarray
    inliers: np.ndarray
    noise_m: float

    def heights(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance of ``points`` (N, 3) to the plane, positive on the camera side."""
        return points.astype(np.float64) @ self.plane[:3] + self.plane[3]


def _ransac(points: np.ndarray, distance_m: float, iterations: int) -> np.ndarray:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    plane, _ = cloud.segment_plane(distance_threshold=distance_m, ransac_n=3, num_iterations=iterations)
    return np.asarray(plane, dtype=np.float64)


def _refit(points: np.ndarray) -> np.ndarray:
    """Least-squares plane through ``points`` (N, 3); unit normal toward the origin (the camera)."""
    p = points.astype(np.float64)
    centre = p.mean(axis=0)
    centred = p - centre
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
    d = -normal @ centre
    return np.append(normal, d) if d > 0 else -np.append(normal, d)


def _tilt_deg(normal: np.ndarray, up: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(normal @ up, -1.0, 1.0))))


def fit_support_plane(points_camera: np.ndarray, *, up_camera: np.ndarray | None = None,
                      distance_m: float = 0.01, sample_size: int = 20_000, iterations: int = 300,
                      attempts: int = 3, seed: int = 0) -> SupportPlane | None:
    """The dominant plane of ``points_camera`` (N, 3) that can hold objects, or ``None``.

    RANSAC and a least-squares refit on its inliers run on a seeded random sample of
    ``sample_size`` points; the inliers are then every point within ``distance_m``. With
    ``up_camera`` (3,) (the world's up in the camera frame), planes tilted more than
    :data:`MAX_TILT_DEG` from it (walls) are set aside and the next largest plane is tried,
    up to ``attempts`` times. A plane must hold 2 % of the points (at least 100).
    """
    import open3d as o3d

    o3d.utility.random.seed(seed)
    rng = np.random.default_rng(seed)
    remaining = np.arange(len(points_camera))
    min_inliers = max(100, len(points_camera) // 50)
    for _ in range(attempts):
        if len(remaining) < min_inliers:
            return None
        sample = points_camera[remaining[rng.integers(0, len(remaining), min(sample_size, len(remaining)))]]
        plane = _ransac(sample, distance_m, iterations)
        near = np.abs(sample @ plane[:3] + plane[3]) < distance_m
        if near.sum() < 3:
            return None
        plane = _refit(sample[near])
        residual = sample.astype(np.float64) @ plane[:3] + plane[3]
        r = residual[np.abs(residual) < distance_m]
        inliers = np.abs(points_camera @ plane[:3].astype(np.float32) + np.float32(plane[3])) < distance_m
        if inliers.sum() < min_inliers:
            return None
        if up_camera is None or _tilt_deg(plane[:3], up_camera) <= MAX_TILT_DEG:
            return SupportPlane(plane=plane, inliers=inliers, noise_m=robust_sigma(r))
        remaining = remaining[~inliers[remaining]]
    return None


def robust_sigma(values: np.ndarray) -> float:
    """Standard deviation estimated from the median absolute deviation (outliers ignored)."""
    return float(1.4826 * np.median(np.abs(values - np.median(values)))) if len(values) else 0.0


def smooth_over_pixels(values: np.ndarray, pixel_index: np.ndarray, shape: tuple[int, int], size: int = 3,
                       ) -> np.ndarray:
    """Mean of ``values`` (N,) over each pixel's ``size`` x ``size`` neighbourhood in the image
    ``shape`` (H, W), counting only the pixels ``pixel_index`` (N,) that carry a value."""
    image = np.zeros(shape, np.float32)
    weight = np.zeros(shape, np.float32)
    image.reshape(-1)[pixel_index] = values  # a view: 3x quicker than .flat's assignment
    weight.reshape(-1)[pixel_index] = 1.0
    total = ndimage.uniform_filter(image, size, mode="constant")
    count = ndimage.uniform_filter(weight, size, mode="constant")
    return (total.reshape(-1)[pixel_index] / np.maximum(count.reshape(-1)[pixel_index], 1e-6)).astype(np.float32)
