"""Geometry operators of DiffusionNet for meshes and point clouds.

Laplacian (cotangent for meshes, robust tufted-cover Laplacian for clouds), lumped mass, generalised
eigenpairs ``L phi = lambda M phi``, tangent frames, spatial gradient operators, HKS and WKS, and a disk
cache keyed by the content hash of the inputs. All pure functions of numpy arrays; float64 inside,
float32 in :class:`Operators`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from shared.errors import CodedError

log = logging.getLogger(__name__)

#: Fewest distinct points (or mesh vertices) operators are computed for.
MIN_POINTS = 10
#: Neighbours of the point-cloud Laplacian, PCA normals and gradient fits.
N_NEIGHBOURS = 30
#: Below this many vertices (or when k is close to V) the eigenproblem is solved densely.
DENSE_EIG_MAX_V = 400
#: Above this many vertices a failed sparse solve raises instead of falling back to a dense one (the
#: dense problem's two (V, V) float64 matrices hold 576 MB at 6,000 vertices).
DENSE_FALLBACK_MAX_V = 6000
#: Eigenpairs (the smallest non-zero ones) the wave kernel signature is built from.
WKS_MAX_EIGENPAIRS = 128
CACHE_VERSION = 1


class DegenerateGeometry(CodedError, ValueError):
    """The input cannot give operators (too few distinct points, no area, eigensolver failed)."""


@dataclass(frozen=True)
class Operators:
    """Operators of one shape with ``V`` vertices and ``k`` eigenpairs (float32).

    ``vertices`` (V, 3); ``faces`` (F, 3) int64 or ``None`` for a cloud; ``mass`` (V,);
    ``laplacian`` (V, V) CSR, positive semi-definite, weak form; ``evals`` (k,) ascending, >= 0;
    ``evecs`` (V, k), mass-orthonormal; ``frames`` (V, 3, 3) rows basis-x, basis-y, normal;
    ``grad_x``/``grad_y`` (V, V) CSR: the gradient of f at i is ``grad_x f + i * grad_y f`` in the frame.
    """

    vertices: np.ndarray
    faces: np.ndarray | None
    mass: np.ndarray
    laplacian: sp.csr_matrix
    evals: np.ndarray
    evecs: np.ndarray
    frames: np.ndarray
    grad_x: sp.csr_matrix
    grad_y: sp.csr_matrix

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    def truncated(self, k: int) -> Operators:
        """The same operators with the first ``min(k, self.k)`` eigenpairs."""
        return replace(self, evals=self.evals[:k], evecs=self.evecs[:, :k])


# --------------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------------


def deduplicate(points: np.ndarray, tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Merge points closer than ``tol`` (on a grid of that size).

    ``points`` (N, 3) -> ``(unique (U, 3) float64, inverse (N,) int64)`` with ``unique[inverse] ~ points``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise DegenerateGeometry("BAD_SHAPE", f"points must be (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise DegenerateGeometry("NOT_FINITE", "points hold NaN or inf")
    keys = np.round(p / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return p[first], inverse.reshape(-1)


def unit_area_normalisation(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (vertex mean) and scale that give the mesh unit total area: ``v' = (v - centre) * scale``."""
    import potpourri3d as pp3d

    v = np.asarray(vertices, dtype=np.float64)
    area = float(pp3d.vertex_areas(v, np.asarray(faces, dtype=np.int64)).sum())
    if not area > 0:
        raise DegenerateGeometry("NO_AREA", "the mesh has zero surface area")
    return v.mean(axis=0), 1.0 / np.sqrt(area)


def _check_count(n: int) -> None:
    if n < MIN_POINTS:
        raise DegenerateGeometry("CLOUD_TOO_SMALL", f"{n} distinct points, at least {MIN_POINTS} needed")


# --------------------------------------------------------------------------------------------------
# Laplacian and mass
# --------------------------------------------------------------------------------------------------


def mesh_laplacian(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent Laplacian (V, V) and lumped vertex areas (V,), both float64."""
    import potpourri3d as pp3d

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    L = pp3d.cotan_laplacian(v, f, denom_eps=1e-10).tocsr()
    mass = pp3d.vertex_areas(v, f)
    mass = mass + 1e-8 * max(float(mass.mean()), 1e-12)
    return L, mass


def point_cloud_laplacian(points: np.ndarray, n_neighbours: int = N_NEIGHBOURS) -> tuple[sp.csr_matrix, np.ndarray]:
    """Robust (tufted-cover) point-cloud Laplacian (V, V) and mass (V,), float64.

    ``points`` must be distinct (see :func:`deduplicate`); ``n_neighbours`` is capped at V - 1.
    """
    import robust_laplacian

    p = np.ascontiguousarray(points, dtype=np.float64)
    _check_count(p.shape[0])
    L, M = robust_laplacian.point_cloud_laplacian(p, mollify_factor=1e-5,
                                                  n_neighbors=min(n_neighbours, p.shape[0] - 1))
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    mean = float(mass[mass > 0].mean()) if (mass > 0).any() else 1.0
    mass = np.where(mass > 0, mass, mean) + 1e-8 * mean
    return L.tocsr(), mass


# --------------------------------------------------------------------------------------------------
# eigenpairs
# --------------------------------------------------------------------------------------------------


def eigenpairs(L: sp.spmatrix, mass: np.ndarray, k: int, retries: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` smallest generalised eigenpairs of ``L phi = lambda diag(mass) phi``.

    Shift-invert Lanczos around 0 on the standard problem ``M^-1/2 L M^-1/2 psi = lambda psi``
    (``phi = M^-1/2 psi``: the same pairs without ARPACK's products with ``M``, 14 % less CPU on
    1,500-point clouds) from a fixed start vector (the same cloud gives the same basis on every call);
    on failure retries with a growing diagonal shift (1e-8 * 10^i), then falls back to a dense solve.
    ``k`` is capped at V - 1. Returns ``(evals (k,), evecs (V, k))`` float64 with
    ``evecs.T @ diag(mass) @ evecs = I`` and ``evals >= 0`` ascending.
    """
    n = L.shape[0]
    k = max(1, min(int(k), n - 1))
    L = sp.csr_matrix(L, dtype=np.float64)
    evals = evecs = None
    if n > DENSE_EIG_MAX_V and k < n // 3:
        eps = 1e-8
        start = np.random.default_rng(0).uniform(0.5, 1.5, n)  # not the constant null vector: no breakdown
        inv_sqrt_mass = 1.0 / np.sqrt(mass)
        A = sp.csr_matrix(sp.diags(inv_sqrt_mass) @ L @ sp.diags(inv_sqrt_mass))
        for i in range(retries):
            shift = eps * 10**i
            try:
                evals, psi = sla.eigsh(A + shift * sp.identity(n), k=k, sigma=eps, v0=start)
                evals, evecs = evals - shift, inv_sqrt_mass[:, None] * psi
                break
            except (RuntimeError, sla.ArpackError, sla.ArpackNoConvergence) as exc:
                log.warning("eigsh failed (attempt %d, shift %.0e): %s", i + 1, shift, exc)
    if evals is None:
        if n > DENSE_FALLBACK_MAX_V:
            raise DegenerateGeometry("EIGEN_FAILED", f"eigensolver failed on {n} vertices")
        try:
            evals, evecs = scipy.linalg.eigh(L.toarray(), np.diag(mass), subset_by_index=[0, k - 1])
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DegenerateGeometry("EIGEN_FAILED", f"dense eigensolver failed: {exc}") from None
    order = np.argsort(evals)
    evals = np.clip(evals[order], 0.0, None)
    evecs = evecs[:, order]
    if not (np.isfinite(evals).all() and np.isfinite(evecs).all()):
        raise DegenerateGeometry("EIGEN_FAILED", "eigenpairs are not finite")
    return evals, evecs


# --------------------------------------------------------------------------------------------------
# normals, frames, gradients
# --------------------------------------------------------------------------------------------------


def mesh_vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: the sum of the unit normals of the incident faces; isolated vertices and
    vertices whose normals cancel get the PCA normal of their neighbourhood."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, f[:, c], fn)
    norm = np.linalg.norm(n, axis=1)
    bad = norm < 1e-12
    if bad.any():
        n[bad] = point_cloud_normals(v)[bad]
        norm[bad] = 1.0
    return n / norm[:, None]


def knn(points: np.ndarray, k: int) -> np.ndarray:
    """(V, k) indices of each point's ``k`` nearest other points (itself excluded)."""
    k = min(k, points.shape[0] - 1)
    _, idx = cKDTree(points).query(points, k=k + 1)
    return idx[:, 1:]


def point_cloud_normals(points: np.ndarray, viewpoint: np.ndarray | None = None,
                        n_neighbours: int = N_NEIGHBOURS) -> np.ndarray:
    """(V, 3) PCA normals over ``n_neighbours`` neighbours, oriented toward ``viewpoint`` (3,) when
    given (a camera), else away from the centroid."""
    p = np.asarray(points, dtype=np.float64)
    nbr = knn(p, n_neighbours)
    local = p[nbr] - p[nbr].mean(axis=1, keepdims=True)
    cov = np.einsum("vki,vkj->vij", local, local)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    ref = (np.asarray(viewpoint, dtype=np.float64)[None] - p) if viewpoint is not None else p - p.mean(axis=0)
    return n * np.where((n * ref).sum(axis=1) < 0, -1.0, 1.0)[:, None]


def tangent_frames(normals: np.ndarray) -> np.ndarray:
    """(V, 3, 3) frames, rows ``basis_x, basis_y, normal``: x is the world x axis (or y where the
    normal is close to x) projected on the tangent plane; ``basis_y = normal x basis_x``."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    ref = np.tile([1.0, 0.0, 0.0], (n.shape[0], 1))
    ref[np.abs(n[:, 0]) >= 0.9] = [0.0, 1.0, 0.0]
    bx = ref - (ref * n).sum(axis=1, keepdims=True) * n
    bx /= np.linalg.norm(bx, axis=1, keepdims=True)
    by = np.cross(n, bx)
    return np.stack([bx, by, n], axis=1)


def mesh_neighbours(L: sp.spmatrix) -> np.ndarray:
    """(V, D) 1-ring neighbour indices from the sparsity of ``L``, padded with -1."""
    A = sp.csr_matrix(L, copy=True)
    A.setdiag(0)
    A.eliminate_zeros()
    degree = np.diff(A.indptr)
    out = -np.ones((A.shape[0], max(int(degree.max(initial=0)), 1)), dtype=np.int64)
    rows = np.repeat(np.arange(A.shape[0]), degree)
    cols = np.arange(A.nnz) - np.repeat(A.indptr[:-1], degree)
    out[rows, cols] = A.indices
    return out


def gradient_operators(vertices: np.ndarray, frames: np.ndarray, neighbours: np.ndarray,
                       eps: float = 1e-4) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Vectorised least-squares gradient: for each vertex, fit g (2,) in its tangent frame with
    ``E g ~ f_j - f_i`` over the neighbours (ridge ``eps`` relative to trace(E^T E), so the fit
    does not depend on the shape's scale). ``neighbours`` (V, K), -1 = none.
    Returns ``(grad_x, grad_y)`` (V, V) CSR."""
    v = np.asarray(vertices, dtype=np.float64)
    n_v, n_k = neighbours.shape
    valid = neighbours >= 0
    safe = np.where(valid, neighbours, np.arange(n_v)[:, None])
    edges = v[safe] - v[:, None, :]
    E = np.stack([np.einsum("vkc,vc->vk", edges, frames[:, 0]),
                  np.einsum("vkc,vc->vk", edges, frames[:, 1])], axis=-1) * valid[..., None]
    lhs = np.einsum("vki,vkj->vij", E, E)
    lhs = lhs + (eps * np.trace(lhs, axis1=1, axis2=2) + 1e-20)[:, None, None] * np.eye(2)
    W = np.linalg.solve(lhs, np.transpose(E, (0, 2, 1)))
    rows = np.repeat(np.arange(n_v), n_k + 1)
    cols = np.concatenate([safe, np.arange(n_v)[:, None]], axis=1).reshape(-1)
    mats = []
    for c in range(2):
        w = W[:, c, :] * valid
        vals = np.concatenate([w, -w.sum(axis=1, keepdims=True)], axis=1).reshape(-1)
        mats.append(sp.csr_matrix((vals, (rows, cols)), shape=(n_v, n_v)))
    return mats[0], mats[1]


# --------------------------------------------------------------------------------------------------
# descriptors
# --------------------------------------------------------------------------------------------------


def hks(evals: np.ndarray, evecs: np.ndarray, n_times: int = 16) -> np.ndarray:
    """Heat kernel signature (V, n_times) at times logspace(-2, 0) (unit-area shapes)."""
    times = np.logspace(-2.0, 0.0, n_times)
    return (evecs[:, :, None] ** 2 * np.exp(-evals[None, :, None] * times[None, None, :])).sum(axis=1)


def wks(evals: np.ndarray, evecs: np.ndarray, mass: np.ndarray, n_energies: int = 128) -> np.ndarray:
    """Wave kernel signature (V, n_energies), each column L2-normalised with the mass."""
    keep = evals > 1e-5
    ev, phi = evals[keep][:WKS_MAX_EIGENPAIRS], evecs[:, keep][:, :WKS_MAX_EIGENPAIRS]
    if ev.size < 2:
        return np.zeros((evecs.shape[0], n_energies))
    log_e = np.log(ev)
    e_min, e_max = log_e[0], log_e[-1]
    sigma = max(7.0 * (e_max - e_min) / n_energies, 1e-6)
    energies = np.linspace(e_min + 2 * sigma, e_max - 2 * sigma, n_energies)
    coefs = np.exp(-((energies[None, :] - log_e[:, None]) ** 2) / (2 * sigma**2))  # (k, E)
    w = (phi**2) @ coefs / np.maximum(coefs.sum(axis=0, keepdims=True), 1e-20)
    return w / np.maximum(np.sqrt((mass[:, None] * w**2).sum(axis=0, keepdims=True)), 1e-20)


# --------------------------------------------------------------------------------------------------
# all together, cached
# --------------------------------------------------------------------------------------------------


def _compute(vertices: np.ndarray, faces: np.ndarray | None, normals: np.ndarray | None, k: int) -> Operators:
    v = np.asarray(vertices, dtype=np.float64)
    _check_count(v.shape[0])
    if faces is not None:
        L, mass = mesh_laplacian(v, faces)
        n = mesh_vertex_normals(v, faces) if normals is None else normals
        neighbours = mesh_neighbours(L)
    else:
        L, mass = point_cloud_laplacian(v)
        n = point_cloud_normals(v) if normals is None else normals
        neighbours = knn(v, N_NEIGHBOURS)
    evals, evecs = eigenpairs(L, mass, k)
    frames = tangent_frames(n)
    gx, gy = gradient_operators(v, frames, neighbours)
    f32 = np.float32
    return Operators(v.astype(f32), None if faces is None else np.asarray(faces, dtype=np.int64),
                     mass.astype(f32), L.astype(f32), evals.astype(f32), evecs.astype(f32),
                     frames.astype(f32), gx.astype(f32), gy.astype(f32))


def content_hash(vertices: np.ndarray, faces: np.ndarray | None, normals: np.ndarray | None) -> str:
    """SHA-1 of the raw bytes of the inputs (a cloud and a mesh with the same vertices differ)."""
    h = hashlib.sha1(f"v{CACHE_VERSION}".encode())
    for name, a in (("v", vertices), ("f", faces), ("n", normals)):
        h.update(name.encode())
        if a is not None:
            a = np.ascontiguousarray(a)
            h.update(a.dtype.str.encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def _save(path: Path, ops: Operators) -> None:
    arrays: dict[str, np.ndarray] = {}
    for f in fields(Operators):
        value = getattr(ops, f.name)
        if sp.issparse(value):
            csr = sp.csr_matrix(value)
            arrays.update({f"{f.name}__data": csr.data, f"{f.name}__indices": csr.indices,
                           f"{f.name}__indptr": csr.indptr, f"{f.name}__shape": np.array(csr.shape)})
        elif value is not None:
            arrays[f.name] = value
    save_npz_atomic(path, arrays)


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` to ``path`` through a temporary file and a rename: concurrent replicas never
    read a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _load(path: Path) -> Operators:
    with np.load(path) as z:
        values = {}
        for f in fields(Operators):
            if f"{f.name}__data" in z:
                values[f.name] = sp.csr_matrix((z[f"{f.name}__data"], z[f"{f.name}__indices"],
                                                z[f"{f.name}__indptr"]), shape=tuple(z[f"{f.name}__shape"]))
            else:
                values[f.name] = z[f.name] if f.name in z.files else None
    return Operators(**values)


def compute_operators(vertices: np.ndarray, faces: np.ndarray | None = None, *, k_eig: int = 128,
                      normals: np.ndarray | None = None, cache_dir: Path | None = None) -> Operators:
    """Operators of a mesh (``faces`` (F, 3)) or a point cloud (``faces=None``), ``vertices`` (V, 3).

    Cloud points must be distinct (:func:`deduplicate`). ``normals`` (V, 3) orient the frames
    (default: face-normal sum for meshes, PCA away from the centroid for clouds). With ``cache_dir``
    the result is stored as ``<sha1>.npz`` and reused when it holds at least ``k_eig`` eigenpairs.
    Raises :class:`DegenerateGeometry`.
    """
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"{content_hash(vertices, faces, normals)}.npz"
        if path.exists():
            try:
                ops = _load(path)
                if ops.k >= min(k_eig, ops.n_vertices - 1) and np.array_equal(ops.vertices,
                                                                               np.float32(vertices)):
                    return ops.truncated(k_eig)
            except (OSError, ValueError, KeyError) as exc:
                log.warning("unreadable operator cache %s (%s); recomputing", path, exc)
    ops = _compute(vertices, faces, normals, k_eig)
    if path is not None:
        _save(path, ops)
    return ops
