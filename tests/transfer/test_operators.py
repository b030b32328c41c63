"""Operators on shapes with known answers, and degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from services.transfer.operators import (
    DegenerateGeometry,
    compute_operators,
    deduplicate,
    eigenpairs,
    hks,
    mesh_laplacian,
    point_cloud_normals,
    wks,
)
from tests.transfer.shapes import icosphere, plane_grid, torus


def test_sphere_spectrum_has_l_l_plus_1_over_r2_with_multiplicities() -> None:
    r = 2.0
    V, F = icosphere(3, radius=r)
    ops = compute_operators(V, F, k_eig=16)
    expected = np.repeat([deg * (deg + 1) / r**2 for deg in range(4)], [2 * deg + 1 for deg in range(4)])
    assert ops.evals[0] == pytest.approx(0.0, abs=1e-4)
    np.testing.assert_allclose(ops.evals[1:], expected[1:], rtol=0.02)


def test_sphere_point_cloud_spectrum_close_to_mesh() -> None:
    V, _ = icosphere(3)
    ops = compute_operators(V, None, k_eig=9)
    np.testing.assert_allclose(ops.evals[1:4], 2.0, rtol=0.03)
    np.testing.assert_allclose(ops.evals[4:9], 6.0, rtol=0.03)


@pytest.mark.parametrize("faces", [True, False], ids=["mesh", "cloud"])
def test_unit_square_neumann_spectrum(faces: bool) -> None:
    V, F = plane_grid(31)
    ops = compute_operators(V, F if faces else None, k_eig=9)
    # pi^2 (m^2 + n^2): 0, 1, 1, 2, 4, 4, 5, 5, 8
    expected = np.array([0, 1, 1, 2, 4, 4, 5, 5, 8]) * np.pi**2
    np.testing.assert_allclose(ops.evals[1:], expected[1:], rtol=0.02)


def test_eigenvectors_are_mass_orthonormal() -> None:
    V, F = torus()
    ops = compute_operators(V, F, k_eig=20)
    gram = ops.evecs.T.astype(np.float64) @ (ops.mass[:, None] * ops.evecs)
    np.testing.assert_allclose(gram, np.eye(20), atol=1e-3)


@pytest.mark.parametrize("faces", [True, False], ids=["mesh", "cloud"])
def test_gradient_of_linear_function_is_its_tangent_projection(faces: bool) -> None:
    V, F = plane_grid(21)
    V = V + np.array([0.0, 0.0, 0.0])
    ops = compute_operators(V, F if faces else None, k_eig=4)
    a = np.array([0.3, -0.7, 0.5])
    f = V @ a
    gx, gy = ops.grad_x @ f, ops.grad_y @ f
    want_x = ops.frames[:, 0] @ a
    want_y = ops.frames[:, 1] @ a
    np.testing.assert_allclose(gx, want_x, atol=1e-3)
    np.testing.assert_allclose(gy, want_y, atol=1e-3)


def test_gradient_on_sphere_is_tangent_part_of_z() -> None:
    V, F = icosphere(3)
    ops = compute_operators(V, F, k_eig=4)
    z = np.array([0.0, 0.0, 1.0])
    g = np.stack([ops.grad_x @ V[:, 2], ops.grad_y @ V[:, 2]], axis=1)
    want = np.stack([ops.frames[:, 0] @ z, ops.frames[:, 1] @ z], axis=1)
    np.testing.assert_allclose(g, want, atol=0.05)


def test_frames_are_orthonormal_and_normals_face_outward() -> None:
    V, F = icosphere(2)
    ops = compute_operators(V, F, k_eig=4)
    gram = np.einsum("vij,vkj->vik", ops.frames, ops.frames)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-5)
    assert (np.einsum("vc,vc->v", ops.frames[:, 2], V) > 0.9).all()
    n = point_cloud_normals(V)
    assert (np.einsum("vc,vc->v", n, V) > 0.9).all()
    toward = point_cloud_normals(V, viewpoint=np.zeros(3))
    assert (np.einsum("vc,vc->v", toward, V) < -0.9).all()


def test_hks_and_wks_shapes_and_isometry_invariance() -> None:
    V, F = torus()
    probe = compute_operators(V, F, k_eig=40)
    k = 20 + int(np.argmax(np.diff(probe.evals[20:]))) + 1  # cut between eigenvalue clusters
    ops = probe.truncated(k)
    R = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    ops_r = compute_operators(V @ R.T, F, k_eig=40).truncated(k)
    h, h_r = hks(ops.evals, ops.evecs), hks(ops_r.evals, ops_r.evecs)
    assert h.shape == (len(V), 16)
    np.testing.assert_allclose(h, h_r, rtol=1e-2, atol=1e-4)
    w = wks(ops.evals, ops.evecs, ops.mass, 32)
    assert w.shape == (len(V), 32) and np.isfinite(w).all()
    np.testing.assert_allclose((ops.mass[:, None] * w**2).sum(axis=0), 1.0, rtol=1e-3)


def test_cache_round_trip_and_larger_k_recomputes(tmp_path) -> None:
    V, F = torus(20, 10)
    a = compute_operators(V, F, k_eig=10, cache_dir=tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    b = compute_operators(V, F, k_eig=6, cache_dir=tmp_path)
    np.testing.assert_array_equal(b.evals, a.evals[:6])
    assert (b.grad_x != a.grad_x).nnz == 0
    c = compute_operators(V, F, k_eig=14, cache_dir=tmp_path)
    assert c.k == 14
    cloud = compute_operators(V, None, k_eig=6, cache_dir=tmp_path)
    assert cloud.faces is None and len(list(tmp_path.glob("*.npz"))) == 2


def test_duplicate_points_are_merged_then_operators_work() -> None:
    V, _ = icosphere(2)
    noisy = np.concatenate([V, V[:50], V[:50] + 1e-9])
    unique, inverse = deduplicate(noisy)
    assert len(unique) == len(V)
    np.testing.assert_allclose(unique[inverse], noisy, atol=1e-6)
    ops = compute_operators(unique, None, k_eig=8)
    assert np.isfinite(ops.evals).all()


def test_tiny_and_degenerate_clouds_give_coded_errors_or_small_k() -> None:
    rng = np.random.default_rng(1)
    with pytest.raises(DegenerateGeometry) as err:
        compute_operators(rng.normal(size=(5, 3)), None)
    assert err.value.code == "CLOUD_TOO_SMALL"
    small = compute_operators(rng.normal(size=(12, 3)), None, k_eig=128)
    assert small.k == 11 and np.isfinite(small.evecs).all()
    line = np.stack([np.linspace(0, 1, 40), np.zeros(40), np.zeros(40)], 1) + rng.normal(scale=1e-4, size=(40, 3))
    ops = compute_operators(line, None, k_eig=8)
    assert np.isfinite(ops.evals).all()
    with pytest.raises(DegenerateGeometry):
        deduplicate(np.array([[0.0, np.nan, 0.0]] * 20))


def test_eigensolver_caps_k_and_falls_back_densely() -> None:
    V, F = icosphere(1)
    L, mass = mesh_laplacian(V, F)
    evals, evecs = eigenpairs(L, mass, k=500)
    assert evals.shape == (len(V) - 1,) and evecs.shape == (len(V), len(V) - 1)
