"""Partial views of a mesh as a depth camera sees them (ray-cast with open3d): the queries of the
transfer's evaluation, benchmark and shape retrieval."""

from __future__ import annotations

import numpy as np

from services.transfer.training import LabelledShape


def render_partial(shape: LabelledShape, rng: np.random.Generator, n_points: int = 2000,
                   image: tuple[int, int] = (200, 150)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast a depth camera at a random viewpoint (3 object radii away, object filling the view).

    Returns ``(points (N, 3), vertex index (N,) nearest each hit, camera position (3,))`` with 0.5 mm
    depth noise, at most ``n_points`` points."""
    import open3d as o3d

    v = shape.vertices
    centre = 0.5 * (v.min(0) + v.max(0))
    radius = float(np.linalg.norm(v - centre, axis=1).max())
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(shape.faces.astype(np.uint32)))
    for _ in range(20):
        d = rng.normal(size=3)
        eye = centre + 3.0 * radius * d / np.linalg.norm(d)
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            fov_deg=45.0, center=centre.tolist(), eye=eye.tolist(), up=_up(d).tolist(),
            width_px=image[0], height_px=image[1])
        hit = scene.cast_rays(rays)
        t = hit["t_hit"].numpy().reshape(-1)
        ok = np.isfinite(t)
        if ok.sum() >= 50:
            break
    r = rays.numpy().reshape(-1, 6)[ok]
    t = t[ok] + rng.normal(scale=5e-4, size=ok.sum()) / np.linalg.norm(r[:, 3:], axis=1)
    points = r[:, :3] + t[:, None] * r[:, 3:]
    tri = shape.faces[hit["primitive_ids"].numpy().reshape(-1)[ok]]
    uv = hit["primitive_uvs"].numpy().reshape(-1, 2)[ok]
    bary = np.stack([1 - uv.sum(1), uv[:, 0], uv[:, 1]], axis=1)
    nearest = tri[np.arange(len(tri)), bary.argmax(axis=1)]
    if len(points) > n_points:
        keep = rng.choice(len(points), n_points, replace=False)
        points, nearest = points[keep], nearest[keep]
    return points, nearest, eye


def _up(direction: np.ndarray) -> np.ndarray:
    up = np.array([0.0, 0.0, 1.0])
    return up if abs(direction @ up) / np.linalg.norm(direction) < 0.95 else np.array([1.0, 0.0, 0.0])
