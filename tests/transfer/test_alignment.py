"""Canonical alignment recovers known similarities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.transfer.alignment import align, align_upright, part_centres
from shared.geometry import axis_angle


def box_surface(centre, size, n, rng) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points on the surface of an axis-aligned box, with their outward face normals."""
    pts, nrm = [], []
    size = np.asarray(size, dtype=np.float64)
    for _ in range(n):
        axis, side = rng.integers(3), rng.choice([-1.0, 1.0])
        p = rng.uniform(-0.5, 0.5, 3) * size
        p[axis] = 0.5 * side * size[axis]
        normal = np.zeros(3)
        normal[axis] = side
        pts.append(p + centre)
        nrm.append(normal)
    return np.array(pts), np.array(nrm)


def hammer(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An asymmetric hammer-like cloud (handle along y, head with a long claw to +x): points,
    normals, part labels (0 handle, 1 head)."""
    hp, hn = box_surface([0, 0, 0], [0.025, 0.25, 0.02], 1500, rng)
    kp, kn = box_surface([0.025, 0.14, 0], [0.12, 0.03, 0.03], 900, rng)
    return np.vstack([hp, kp]), np.vstack([hn, kn]), np.r_[np.zeros(1500, int), np.ones(900, int)]


def rotation_error_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(A @ B.T) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("seed", range(4))
def test_part_axis_alignment_recovers_a_known_similarity_from_a_partial_view(seed: int) -> None:
    rng = np.random.default_rng(seed)
    X, N, labels = hammer(rng)
    names = ["handle", "head"]
    R_true = Rotation.random(random_state=seed).as_matrix()
    s_true, t_true = 2.5, rng.normal(size=3)
    view = rng.normal(size=3)
    visible = (N @ view) > 0  # the faces toward a camera in direction ``view``
    query = s_true * X[visible] @ R_true.T + t_true
    centres = part_centres(query, labels[visible], names)
    result = align(query, X, pairs=[("handle", "handle"), ("head", "head")], query_centres=centres,
                   exemplar_centres=part_centres(X, labels, names))
    assert result.method == "part_axis"
    assert result.axis_pairs == [("handle", "handle"), ("head", "head")]
    assert rotation_error_deg(result.transform.rotation, R_true.T) < 5.0
    assert result.transform.scale == pytest.approx(1 / s_true, rel=0.05)
    back = result.transform.apply(query)
    assert np.linalg.norm(back - X[visible], axis=1).mean() < 0.01  # 4 % of the length
    T = result.transform.matrix()
    np.testing.assert_allclose(T[:3, :3] @ query[0] + T[:3, 3], back[0], atol=1e-9)


def test_principal_axis_fallback_without_part_centres() -> None:
    rng = np.random.default_rng(7)
    X, _, _ = hammer(rng)
    R_true = Rotation.random(random_state=3).as_matrix()
    query = X @ R_true.T
    result = align(query, X)
    assert result.method == "principal_axis" and result.axis_pairs == []
    assert rotation_error_deg(result.transform.rotation, R_true.T) < 5.0
    assert result.chamfer < 0.003


def mug(rng, radius_m: float = 0.04, height_m: float = 0.09, handle_x_m: float = 0.055,
        handle_size_m: tuple[float, float, float] = (0.03, 0.012, 0.06)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mug-like cloud standing on z = 0: a cylinder with a 3 mm wall, open at the top (outer and
    inner wall, the floor inside) and a handle box on +x; points, outward normals, part labels
    (0 body, 1 handle)."""
    parts, normals = [], []
    for radius, sign in ((radius_m, 1.0), (radius_m - 0.003, -1.0)):
        phi, z = rng.uniform(0, 2 * np.pi, 2000), rng.uniform(0, height_m, 2000)
        parts.append(np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=1))
        normals.append(sign * np.stack([np.cos(phi), np.sin(phi), np.zeros(2000)], axis=1))
    r, a = (radius_m - 0.003) * np.sqrt(rng.random(600)), rng.uniform(0, 2 * np.pi, 600)
    parts.append(np.stack([r * np.cos(a), r * np.sin(a), np.full(600, 0.006)], axis=1))
    normals.append(np.tile([0.0, 0.0, 1.0], (600, 1)))
    hp, hn = box_surface([handle_x_m, 0.0, height_m / 2], handle_size_m, 700, rng)
    n_body = sum(len(p) for p in parts)
    return np.vstack([*parts, hp]), np.vstack([*normals, hn]), np.r_[np.zeros(n_body, int), np.ones(700, int)]


def upright_view(X: np.ndarray, N: np.ndarray, yaw_deg: float, camera: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``X`` a camera in world direction ``camera`` sees, after turning ``X`` by
    ``yaw_deg`` about z and setting it on a table at z = 0.75; the query and the true rotation."""
    R = axis_angle([0.0, 0.0, 1.0], np.radians(yaw_deg))
    visible = (N @ (R.T @ np.asarray(camera))) > 0
    return X[visible] @ R.T + np.array([0.5, -0.1, 0.75]), visible


@pytest.mark.parametrize("yaw_deg", [35.0, 160.0, 250.0])
@pytest.mark.parametrize("camera", [[-0.3, -1.0, 0.4], [1.0, -0.5, 0.3]])
def test_upright_search_recovers_the_yaw_of_a_mug_standing_on_the_table(yaw_deg: float, camera: list[float]) -> None:
    rng = np.random.default_rng(int(yaw_deg))
    X, N, _ = mug(rng)
    query, visible = upright_view(X, N, yaw_deg, camera)
    result = align(query, X, up=np.array([0.0, 0.0, 1.0]))
    assert result.method in ("upright", "principal_axis")  # whichever fits better
    upright = align_upright(query, X, cKDTree(X), np.array([0.0, 0.0, 1.0]))
    for found in (result, upright):
        R_true = axis_angle([0.0, 0.0, 1.0], np.radians(yaw_deg))
        assert rotation_error_deg(found.transform.rotation, R_true.T) < 2.0
        assert np.linalg.norm(found.transform.apply(query) - X[visible], axis=1).mean() < 0.002


def test_upright_search_puts_another_mugs_handle_on_the_exemplars_handle() -> None:
    X, _, labels = mug(np.random.default_rng(0))
    Y, N, labels_y = mug(np.random.default_rng(1), radius_m=0.045, height_m=0.075, handle_x_m=0.06,
                         handle_size_m=(0.03, 0.012, 0.05))
    query, visible = upright_view(Y, N, 160.0, [0.2, 1.0, 0.5])
    result = align_upright(query, X, cKDTree(X), np.array([0.0, 0.0, 1.0]))
    assert result.method == "upright"
    _, nearest = cKDTree(X).query(result.transform.apply(query[labels_y[visible] == 1]))
    assert (labels[nearest] == 1).mean() > 0.8
