"""Small ray-cast RGB-D scenes with ground truth for the perception tests (open3d RaycastingScene).

Objects stand on a table whose top is the world plane z = 0; the camera looks down at it from
``eye``. Depth gets Gaussian noise growing with the squared distance (a structured-light sensor)
and a few dropped pixels; each pixel knows which object it shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from shared.wire.common import Frame

W, H = 640, 480
K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


@dataclass
class Rendered:
    """A frame and its ground truth: ``instance`` (H, W) int, -1 background, 0 table, i + 1 the
    i-th object; ``vertices`` the world vertices of each object's mesh."""

    frame: Frame
    instance: np.ndarray
    vertices: list[np.ndarray]

    def object_mask(self, i: int = 0) -> np.ndarray:
        return self.instance == i + 1


def look_at(eye: tuple[float, float, float], target: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """T_world_camera (4, 4) of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    eye_v, target_v = np.asarray(eye, float), np.asarray(target, float)
    z = target_v - eye_v
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye_v
    return T


def table(size_m: tuple[float, float] = (1.2, 0.9)) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_box(size_m[0], size_m[1], 0.03)
    return mesh.translate((-size_m[0] / 2, -size_m[1] / 2, -0.03))


def box(size_m: tuple[float, float, float], at: tuple[float, float] = (0.0, 0.0), yaw_deg: float = 0.0):
    mesh = o3d.geometry.TriangleMesh.create_box(*size_m).translate((-size_m[0] / 2, -size_m[1] / 2, 0.0))
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, np.radians(yaw_deg))), center=(0, 0, 0))
    return mesh.translate((at[0], at[1], 0.0))


def cylinder(radius_m: float, height_m: float, at: tuple[float, float] = (0.0, 0.0)):
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius_m, height_m, resolution=48)
    return mesh.translate((at[0], at[1], height_m / 2))


def mug(at: tuple[float, float] = (0.0, 0.0), radius_m: float = 0.04, height_m: float = 0.1):
    """A cylinder with a torus handle on its +x side."""
    handle = o3d.geometry.TriangleMesh.create_torus(torus_radius=0.028, tube_radius=0.007)
    handle.rotate(o3d.geometry.get_rotation_matrix_from_xyz((np.pi / 2, 0, 0)), center=(0, 0, 0))
    handle.translate((radius_m + 0.012, 0.0, height_m / 2))
    return (cylinder(radius_m, height_m) + handle).translate((at[0], at[1], 0.0))


def hammer(at: tuple[float, float] = (0.0, 0.0), yaw_deg: float = 0.0):
    """A handle (box 0.28 x 0.03 x 0.025) lying on the table with a head (box) at its +x end."""
    handle = box((0.28, 0.03, 0.025))
    head = box((0.035, 0.11, 0.035), at=(0.14, 0.0))
    mesh = handle + head
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, np.radians(yaw_deg))), center=(0, 0, 0))
    return mesh.translate((at[0], at[1], 0.0))


def render(objects: list[tuple[o3d.geometry.TriangleMesh, tuple[float, float, float]]],
           T_world_camera: np.ndarray, *, noise_at_1m: float = 0.003, dropout: float = 0.01,
           seed: int = 0) -> Rendered:
    """Ray-cast ``objects`` (mesh, RGB in [0, 1]) on the table from ``T_world_camera``."""
    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    meshes = [(table(), (0.25, 0.25, 0.27)), *objects]
    for mesh, _ in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    dirs_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    dirs = dirs_cam @ T_world_camera[:3, :3].T
    origins = np.broadcast_to(T_world_camera[:3, 3], dirs.shape)
    rays = np.concatenate([origins, dirs], axis=-1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    depth = hit["t_hit"].numpy().astype(np.float32)  # ray z component is 1: t is the depth
    ids = hit["geometry_ids"].numpy().astype(np.int64)
    missed = ~np.isfinite(depth)
    ids[missed] = -1
    normals = hit["primitive_normals"].numpy()
    shade = 0.45 + 0.55 * np.abs(np.einsum("hwc,hwc->hw", normals, -dirs / np.linalg.norm(dirs, axis=-1)[..., None]))
    palette = np.array([c for _, c in meshes])
    rgb = palette[np.clip(ids, 0, None)] * shade[..., None] + rng.normal(0, 0.02, (H, W, 3))
    rgb[missed] = 0.0
    depth[missed] = 0.0
    depth = depth + rng.normal(0, 1, depth.shape).astype(np.float32) * np.float32(noise_at_1m) * depth**2
    depth[missed | (rng.random(depth.shape) < dropout)] = 0.0
    frame = Frame(rgb=(np.clip(rgb, 0, 1) * 255).astype(np.uint8), depth=depth.astype(np.float32), K=K,
                  T_world_camera=T_world_camera)
    return Rendered(frame=frame, instance=ids,
                    vertices=[np.asarray(m.vertices) for m, _ in objects])
