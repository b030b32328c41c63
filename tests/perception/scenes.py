"""Rendered test scenes for perception: the project's renderer (``database.render``) with its
sensor noise and ground truth, meshes generated once per process (generation is the slow part)."""

from __future__ import annotations

from functools import cache, lru_cache

import numpy as np

from database.render import PlacedObject, look_at, place_on_table, render, sample_camera_pose
from database.shapes import LabelledMesh, generate
from shared.scene import Scene, scene_to_frame
from shared.wire.common import Frame


@cache
def mesh(object_class: str, seed: int = 0) -> LabelledMesh:
    return generate(object_class, seed)


def cube(edge_m: float) -> LabelledMesh:
    """A single-part cube centred at the origin."""
    corners = (np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float) - 0.5) * edge_m
    faces = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
                      [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
    return LabelledMesh(corners, faces, np.zeros(8, np.int64), ("body",), "cube")


@lru_cache(maxsize=16)
def scene(object_classes: tuple[str, ...], seed: int) -> Scene:
    """The objects in resting pose on the table, seen from a random robot-camera pose (noisy depth).
    Cached: do not modify the scene."""
    rng = np.random.default_rng([seed, 7])
    placed = place_on_table([mesh(c) for c in object_classes], rng)
    target = np.mean([o.T_world_object[:3, 3] for o in placed], axis=0) if placed else np.array([0.55, 0.0, 0.0])
    target[2] = 0.02
    return render(placed, sample_camera_pose(rng, target), seed=seed)


def empty_table(seed: int = 0) -> Scene:
    return render([], look_at(np.array([0.1, 0.0, 0.6]), np.array([0.55, 0.0, 0.0])), seed=seed)


def tiny_cube(edge_m: float = 0.01, seed: int = 0) -> Scene:
    """One small cube seen from 0.85 m: a few dozen pixels."""
    T = np.eye(4)
    T[:3, 3] = [0.55, 0.0, edge_m / 2]
    obj = PlacedObject("cube", cube(edge_m), T, np.array([[0.8, 0.1, 0.1]]))
    return render([obj], look_at(np.array([0.0, 0.0, 0.6]), np.array([0.55, 0.0, 0.0])), seed=seed)


def frame(s: Scene) -> Frame:
    """The scene as a wire frame without the renderer's ground-truth mask (a camera has none)."""
    return scene_to_frame(s).model_copy(update={"mask": None})


def object_mask(s: Scene, i: int = 0) -> np.ndarray:
    """Ground-truth silhouette (H, W) bool of the ``i``-th object (0-based)."""
    assert s.instance_ids is not None
    return s.instance_ids == i + 1


def object_vertices_world(s: Scene, meshes: list[LabelledMesh], i: int = 0) -> np.ndarray:
    """(V, 3) world vertices of the ``i``-th object's mesh."""
    T = s.objects[i].T_world_object
    return meshes[i].vertices @ T[:3, :3].T + T[:3, 3]
