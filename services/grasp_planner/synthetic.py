"""Single-view partial clouds of primitive objects standing on a table, with known geometry.

Used by the benchmark and the tests: points are sampled uniformly by area on the object's surface
(the face on the table excluded; all of a rod lying on it), and only those facing the camera are
kept (exact self-occlusion for convex shapes); normals are the true outward normals, which face
the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A camera 0.75 m from the origin side of the workspace at about 45 degrees elevation.
DEFAULT_CAMERA = np.array([0.0, -0.45, 0.55])


@dataclass(frozen=True)
class PartialCloud:
    points: np.ndarray  # (N, 3) float32
    normals: np.ndarray  # (N, 3) float32
    camera_position: np.ndarray  # (3,)


def _visible(points: np.ndarray, normals: np.ndarray, camera: np.ndarray, n_points: int,
             noise_m: float, rng: np.random.Generator) -> PartialCloud:
    facing = np.sum((camera - points) * normals, axis=1) > 0
    pts, nrm = points[facing], normals[facing]
    if len(pts) > n_points:
        keep = rng.choice(len(pts), n_points, replace=False)
        pts, nrm = pts[keep], nrm[keep]
    if noise_m > 0:
        pts = pts + rng.normal(0.0, noise_m, pts.shape)
    return PartialCloud(pts.astype(np.float32), nrm.astype(np.float32), np.asarray(camera, dtype=float))


def box_cloud(size_m: tuple[float, float, float], centre_xy: tuple[float, float] = (0.5, 0.0),
              yaw_rad: float = 0.0, table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA,
              n_points: int = 3000, noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """A box of ``size_m`` (x, y, z) standing on the table at ``centre_xy``, turned by ``yaw_rad``."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size_m, dtype=float) / 2
    faces = [(axis, sign) for axis in range(3) for sign in (-1.0, 1.0) if not (axis == 2 and sign < 0)]
    areas = np.array([4 * np.prod(np.delete(half, axis)) for axis, _ in faces])
    n_total = 4 * n_points
    counts = rng.multinomial(n_total, areas / areas.sum())
    pts, nrm = [], []
    for (axis, sign), n in zip(faces, counts, strict=True):
        p = rng.uniform(-half, half, (n, 3))
        p[:, axis] = sign * half[axis]
        nv = np.zeros((n, 3))
        nv[:, axis] = sign
        pts.append(p)
        nrm.append(nv)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m + half[2]])
    points = np.vstack(pts) @ rot.T + offset
    return _visible(points, np.vstack(nrm) @ rot.T, camera, n_points, noise_m, rng)


def cylinder_cloud(radius_m: float, height_m: float, centre_xy: tuple[float, float] = (0.5, 0.0),
                   table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000,
                   noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """An upright cylinder (axis = world z) standing on the table at ``centre_xy``."""
    rng = np.random.default_rng(seed)
    side, cap = 2 * np.pi * radius_m * height_m, np.pi * radius_m**2
    n_total = 4 * n_points
    n_side = round(n_total * side / (side + cap))
    phi = rng.uniform(0, 2 * np.pi, n_side)
    side_n = np.stack([np.cos(phi), np.sin(phi), np.zeros(n_side)], axis=1)
    side_p = radius_m * side_n + np.stack([np.zeros(n_side), np.zeros(n_side),
                                           rng.uniform(0, height_m, n_side)], axis=1)
    n_cap = n_total - n_side
    rr = radius_m * np.sqrt(rng.uniform(0, 1, n_cap))
    th = rng.uniform(0, 2 * np.pi, n_cap)
    cap_p = np.stack([rr * np.cos(th), rr * np.sin(th), np.full(n_cap, height_m)], axis=1)
    cap_n = np.tile([0.0, 0.0, 1.0], (n_cap, 1))
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m])
    return _visible(np.vstack([side_p, cap_p]) + offset, np.vstack([side_n, cap_n]), camera, n_points,
                    noise_m, rng)


def rod_cloud(radius_m: float, length_m: float, centre_xy: tuple[float, float] = (0.5, 0.0), yaw_rad: float = 0.0,
              table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000,
              noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """A rod (a cylinder with its axis along x turned by ``yaw_rad``) lying on the table at ``centre_xy``."""
    rng = np.random.default_rng(seed)
    n_total = 4 * n_points
    phi = rng.uniform(0, 2 * np.pi, n_total)
    radial = np.stack([np.zeros(n_total), np.cos(phi), np.sin(phi)], axis=1)
    points = radius_m * radial + np.stack([rng.uniform(-length_m / 2, length_m / 2, n_total),
                                           np.zeros(n_total), np.zeros(n_total)], axis=1)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m + radius_m])
    return _visible(points @ rot.T + offset, radial @ rot.T, camera, n_points, noise_m, rng)
