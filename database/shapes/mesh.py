"""Triangle-mesh utilities shared by the generator, the exemplar library and the renderer:
decimation, topology checks and the resting pose on a table."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

from shared.geometry import rotation_between

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeshCheck:
    """Topology and quality of a triangle mesh."""

    n_vertices: int
    n_faces: int
    edge_manifold: bool  # every edge has at most two faces
    watertight: bool  # every edge has exactly two faces, used once in each direction
    vertex_manifold: bool  # the faces around each vertex form one fan
    n_components: int
    genus: int  # from the Euler characteristic of a closed, connected, oriented mesh; -1 otherwise
    unreferenced_vertices: int
    degenerate_faces: int  # zero area or repeated vertex
    min_angle_deg: float

    @property
    def closed_manifold(self) -> bool:
        return (self.watertight and self.vertex_manifold and self.n_components == 1
                and self.unreferenced_vertices == 0 and self.degenerate_faces == 0)


def _undirected_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3F, 2) directed half-edges and their undirected keys (3F,)."""
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1 if faces.size else 0
    key = np.minimum(half[:, 0], half[:, 1]) * n + np.maximum(half[:, 0], half[:, 1])
    return half, key


def _vertex_manifold(faces: np.ndarray, n_vertices: int) -> bool:
    """Each vertex's incident faces are connected through the edges they share at that vertex."""
    n_f = len(faces)
    half, key = _undirected_edges(faces)
    face_of_half = np.tile(np.arange(n_f), 3)
    order = np.argsort(key, kind="stable")
    same = np.nonzero(key[order][1:] == key[order][:-1])[0]
    fa, fb = face_of_half[order[same]], face_of_half[order[same + 1]]
    va, vb = half[order[same], 0], half[order[same], 1]
    # nodes: corners (vertex, face); two corners of one vertex are joined across a shared edge
    corners = np.unique(faces.ravel().astype(np.int64) * n_f + np.repeat(np.arange(n_f), 3))
    src = np.searchsorted(corners, np.concatenate([va * n_f + fa, vb * n_f + fa]))
    dst = np.searchsorted(corners, np.concatenate([va * n_f + fb, vb * n_f + fb]))
    g = sparse.coo_matrix((np.ones(len(src)), (src, dst)), shape=(len(corners), len(corners)))
    _, comp = connected_components(g, directed=False)
    fans = np.unique(np.stack([corners // n_f, comp], 1), axis=0)[:, 0]
    return bool(np.all(np.bincount(fans, minlength=n_vertices) <= 1))


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshCheck:
    """Topology and triangle quality of (V, 3) vertices and (F, 3) faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    half, key = _undirected_edges(f)
    _, edge_use = np.unique(key, return_counts=True)
    directed = half[:, 0] * len(v) + half[:, 1]
    oriented = len(np.unique(directed)) == len(directed)
    edge_manifold = bool(np.all(edge_use <= 2))
    watertight = bool(np.all(edge_use == 2)) and oriented
    g = sparse.coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(len(v), len(v)))
    referenced = np.zeros(len(v), bool)
    referenced[f.ravel()] = True
    _, comp = connected_components(g, directed=False)
    n_components = len(np.unique(comp[referenced]))
    e = f[:, [1, 2, 0]]
    a, b = v[e] - v[f], v[f[:, [2, 0, 1]]] - v[f]
    cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-300)
    angles = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    area2 = np.linalg.norm(np.cross(a[:, 0], b[:, 0]), axis=-1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    degenerate = int(np.count_nonzero(repeated | (area2 <= 1e-14)))
    vertex_manifold = edge_manifold and _vertex_manifold(f, len(v))
    genus = -1
    if watertight and n_components == 1:
        chi = int(referenced.sum()) - len(edge_use) + len(f)
        genus = (2 - chi) // 2
    return MeshCheck(len(v), len(f), edge_manifold, watertight, vertex_manifold, n_components, genus,
                     int((~referenced).sum()), degenerate, float(angles.min()) if len(f) else 0.0)


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a mesh file (.ply, .obj, .off, .stl),
    in file vertex order; ``ValueError`` if it holds no triangles."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"{path}: no triangle mesh could be read")
    return v, f


def decimate(vertices: np.ndarray, faces: np.ndarray, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation (open3d) to about ``target_faces``, then cleanup of
    degenerate faces and unreferenced vertices.

    The vertices are first jittered by a deterministic 1e-4 of the mean edge length: exactly
    coplanar grid-aligned patches (flat pan bottoms, blades) make ties that slow open3d's collapse
    queue by 10x."""
    import open3d as o3d

    edge = np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1).mean()
    jittered = vertices + np.random.default_rng(0).normal(0.0, 1e-4 * edge, vertices.shape)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(jittered), o3d.utility.Vector3iVector(faces))
    mesh = mesh.simplify_quadric_decimation(int(target_faces))
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The connected component with the most faces, vertices re-indexed."""
    n = len(vertices)
    half, _ = _undirected_edges(faces)
    g = sparse.coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    face_comp = comp[faces[:, 0]]
    keep_faces = faces[face_comp == np.bincount(face_comp).argmax()]
    used = np.unique(keep_faces)
    remap = np.full(n, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[keep_faces]


def volume_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centre of mass (3,) of the solid bounded by a closed, outward-oriented mesh."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return ((a + b + c) / 4.0 * vol[:, None]).sum(0) / vol.sum()


def resting_pose(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_table_object``: a stable pose of the object on a table whose surface is z = 0.

    The object is rotated so that the convex-hull facet under its centre of mass (the first one
    the downward ray from the centre of mass crosses) lies flat on the table, then lifted so its
    lowest point touches z = 0. For objects designed upright or lying flat in the canonical frame
    this is a small tilt (a hammer rests on its head and the handle end)."""
    com = volume_centroid(vertices, faces)
    hull = ConvexHull(vertices)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    down = np.array([0.0, 0.0, -1.0])
    # the downward ray from the (interior) centre of mass leaves the hull through the facet facing
    # down with the nearest plane crossing: t = -(n . com + d) / (n . down)
    facing = normals @ down
    t = np.full(len(normals), np.inf)
    t[facing > 1e-9] = -(normals[facing > 1e-9] @ com + offsets[facing > 1e-9]) / facing[facing > 1e-9]
    exit_facet = int(np.argmin(t))
    n = normals[exit_facet]
    rot = rotation_between(n, down)
    T = np.eye(4)
    T[:3, :3] = rot
    rotated = vertices @ rot.T
    T[:3, 3] = [0.0, 0.0, -rotated[:, 2].min()]
    return T


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def project_to_surface(sdf, points: np.ndarray, step_m: float, iterations: int = 2) -> np.ndarray:
    """Newton steps ``p -= f(p) grad f / |grad f|^2`` onto the zero set of ``sdf`` (central
    differences with step ``step_m``)."""
    p = points.copy()
    offsets = np.vstack([np.eye(3), -np.eye(3)]) * step_m
    for _ in range(iterations):
        vals = sdf(np.concatenate([p, *(p + o for o in offsets)]))
        f0, rest = vals[: len(p)], vals[len(p):].reshape(6, len(p))
        grad = (rest[:3] - rest[3:]).T / (2 * step_m)
        g2 = np.maximum((grad * grad).sum(1), 1e-12)
        p -= (f0 / g2)[:, None] * grad
    return p


def relax(vertices: np.ndarray, faces: np.ndarray, sdf, step_m: float, iterations: int = 8,
          rate: float = 0.5) -> np.ndarray:
    """Tangential smoothing of the vertices (towards the 1-ring centroid, within the tangent plane)
    with reprojection onto the zero set of ``sdf``: evens out triangle shapes, keeps the surface.
    Moves that would flip a face are not taken."""
    v = vertices.copy()
    half, _ = _undirected_edges(faces)
    n_v = len(v)
    adj = sparse.coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(n_v, n_v)).tocsr()
    adj.data[:] = 1.0
    degree = np.asarray(adj.sum(1)).ravel()
    for _ in range(iterations):
        normals = vertex_normals(v, faces)
        d = adj @ v / degree[:, None] - v
        d -= (d * normals).sum(1, keepdims=True) * normals
        moved = project_to_surface(sdf, v + rate * d, step_m)
        before = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        after = np.cross(moved[faces[:, 1]] - moved[faces[:, 0]], moved[faces[:, 2]] - moved[faces[:, 0]])
        flipped = (before * after).sum(1) <= 0.2 * np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1)
        stay = np.zeros(n_v, bool)
        stay[faces[flipped].ravel()] = True
        v = np.where(stay[:, None], v, moved)
    return v


def _interior_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every undirected edge of a closed mesh: its two faces (E, 2), the directed edge (a, b)
    of the first face (E, 2), and the two opposite vertices (c in face 0, d in face 1) (E, 2)."""
    n_f = len(faces)
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    opposite = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    face_of = np.tile(np.arange(n_f), 3)
    n = int(faces.max()) + 1
    key = np.minimum(half[:, 0], half[:, 1]) * n + np.maximum(half[:, 0], half[:, 1])
    order = np.argsort(key, kind="stable")
    first, second = order[0::2], order[1::2]
    return (np.stack([face_of[first], face_of[second]], 1), half[first],
            np.stack([opposite[first], opposite[second]], 1))


def delaunay_flips(vertices: np.ndarray, faces: np.ndarray, rounds: int = 6,
                   max_dihedral_deg: float = 15.0) -> np.ndarray:
    """Flip edges whose opposite angles sum above 180 degrees (intrinsic Delaunay, extrinsically
    on near-flat pairs only, so creases stay), in rounds of independent flips. Returns new faces."""
    f = faces.copy()
    cos_max = np.cos(np.radians(max_dihedral_deg))
    rng = np.random.default_rng(0)
    for _ in range(rounds):
        pair, ab, cd = _interior_edges(f)
        a, b, c, d = ab[:, 0], ab[:, 1], cd[:, 0], cd[:, 1]

        def angle(at: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
            u, w = vertices[p] - vertices[at], vertices[q] - vertices[at]
            return np.arccos(np.clip((u * w).sum(1) / np.maximum(
                np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-300), -1, 1))

        n0 = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
        n1 = np.cross(vertices[a] - vertices[b], vertices[d] - vertices[b])
        flat = (n0 * n1).sum(1) >= cos_max * np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1)
        n = len(vertices)
        existing = np.unique(np.minimum(f[:, [0, 1, 2]], f[:, [1, 2, 0]]) * n
                             + np.maximum(f[:, [0, 1, 2]], f[:, [1, 2, 0]]))
        new_key = np.minimum(c, d) * n + np.maximum(c, d)
        cand = (angle(c, a, b) + angle(d, a, b) > np.pi + 1e-6) & flat & (c != d) & ~np.isin(new_key, existing)
        # the new faces must keep their orientation (no fold in the quad)
        m0 = np.cross(vertices[d] - vertices[a], vertices[c] - vertices[a])
        m1 = np.cross(vertices[b] - vertices[d], vertices[c] - vertices[d])
        cand &= ((m0 * n0).sum(1) > 0) & ((m1 * n0).sum(1) > 0)
        idx = np.nonzero(cand)[0]
        if len(idx) == 0:
            break
        prio = rng.random(len(idx))
        face_best = np.full(len(f), np.inf)
        np.minimum.at(face_best, pair[idx, 0], prio)
        np.minimum.at(face_best, pair[idx, 1], prio)
        take = idx[(face_best[pair[idx, 0]] == prio) & (face_best[pair[idx, 1]] == prio)]
        # one flip per new edge key in this round
        _, first = np.unique(new_key[take], return_index=True)
        take = take[first]
        f[pair[take, 0]] = np.stack([a[take], d[take], c[take]], 1)
        f[pair[take, 1]] = np.stack([d[take], b[take], c[take]], 1)
    return f
