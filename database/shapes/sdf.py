"""Signed-distance primitives and marching tetrahedra: the geometry kernel of the shape generator.

An SDF here is a callable ``(N, 3) float64 points -> (N,) float64``, negative inside, zero on the
surface. Most primitives are *bounds* rather than exact distances away from the surface (max of
slab distances); that is enough for meshing, which only needs the sign and a locally linear value.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

SDF = Callable[[np.ndarray], np.ndarray]


# ---- transforms -----------------------------------------------------------------------------


def rotation(axis: str, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about ``"x"``, ``"y"`` or ``"z"``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def placed(sdf: SDF, origin: Sequence[float] = (0.0, 0.0, 0.0), rot: np.ndarray | None = None) -> SDF:
    """``sdf`` defined in a local frame, placed at ``origin`` with local axes ``rot`` (columns)."""
    o = np.asarray(origin, dtype=np.float64)
    r = np.eye(3) if rot is None else np.asarray(rot, dtype=np.float64)

    def f(p: np.ndarray) -> np.ndarray:
        return sdf((p - o) @ r)

    return f


# ---- booleans -------------------------------------------------------------------------------


def union(*sdfs: SDF) -> SDF:
    def f(p: np.ndarray) -> np.ndarray:
        return np.min([s(p) for s in sdfs], axis=0)

    return f


def smooth_union(sdfs: Sequence[SDF], k_m: float) -> SDF:
    """Polynomial smooth minimum: a fillet of about ``k_m`` where surfaces meet."""

    def f(p: np.ndarray) -> np.ndarray:
        d = sdfs[0](p)
        for s in sdfs[1:]:
            e = s(p)
            h = np.clip(0.5 + 0.5 * (e - d) / k_m, 0.0, 1.0)
            d = e * (1 - h) + d * h - k_m * h * (1 - h)
        return d

    return f


def subtract(a: SDF, *cutters: SDF) -> SDF:
    """``a`` minus the union of ``cutters``."""

    def f(p: np.ndarray) -> np.ndarray:
        d = a(p)
        for c in cutters:
            d = np.maximum(d, -c(p))
        return d

    return f


def intersect(*sdfs: SDF) -> SDF:
    def f(p: np.ndarray) -> np.ndarray:
        return np.max([s(p) for s in sdfs], axis=0)

    return f


def half_space(normal: Sequence[float], offset_m: float) -> SDF:
    """Points with ``dot(p, n) <= offset`` (``n`` normalised)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)

    def f(p: np.ndarray) -> np.ndarray:
        return p @ n - offset_m

    return f


# ---- primitives -----------------------------------------------------------------------------


def _interp(u: np.ndarray, knots: Sequence[float], values: Sequence[float]) -> np.ndarray:
    return np.interp(u, np.asarray(knots, float), np.asarray(values, float))


def revolve(knots_m: Sequence[float], radii_m: Sequence[float], axis: int = 2,
            ellipticity: float = 1.0, ripple: tuple[int, float] = (0, 0.0)) -> SDF:
    """Solid of revolution about coordinate ``axis``: radius ``radii_m`` at positions ``knots_m``
    (piecewise linear, closed by flat caps at both ends). ``ellipticity`` scales the second
    cross-section coordinate (oval grips); ``ripple = (n, amp_m)`` adds ``n`` lengthwise flutes."""
    a = axis
    b, c = [i for i in range(3) if i != a]
    lo, hi = float(knots_m[0]), float(knots_m[-1])
    n_flutes, amp = ripple
    # slope correction keeps the value close to a distance on tapered profiles
    slope = np.gradient(np.asarray(radii_m, float), np.asarray(knots_m, float))

    def f(p: np.ndarray) -> np.ndarray:
        s = p[:, a]
        y, z = p[:, b], p[:, c] / ellipticity
        rho = np.hypot(y, z)
        r = _interp(s, knots_m, radii_m)
        if n_flutes:
            r = r + amp * np.cos(n_flutes * np.arctan2(z, y))
        k = np.sqrt(1 + _interp(s, knots_m, slope) ** 2)
        return np.maximum((rho - r) / k, np.maximum(lo - s, s - hi))

    return f


def plate(knots_m: Sequence[float], half_width_m: Sequence[float], half_thickness_m: Sequence[float],
          width_offset_m: Sequence[float] | None = None, thickness_offset_m: Sequence[float] | None = None,
          rounding_m: float = 0.0) -> SDF:
    """A flat bar along x between ``knots_m[0]`` and ``knots_m[-1]``: half-width in y and
    half-thickness in z per knot, centre line bent by ``width_offset_m`` (y) and
    ``thickness_offset_m`` (z). ``rounding_m`` rounds its edges (dimensions stay the outer ones)."""
    zeros = [0.0] * len(knots_m)
    cy = zeros if width_offset_m is None else width_offset_m
    cz = zeros if thickness_offset_m is None else thickness_offset_m
    lo, hi = float(knots_m[0]), float(knots_m[-1])
    r = rounding_m

    def f(p: np.ndarray) -> np.ndarray:
        u = p[:, 0]
        dy = np.abs(p[:, 1] - _interp(u, knots_m, cy)) - _interp(u, knots_m, half_width_m) + r
        dz = np.abs(p[:, 2] - _interp(u, knots_m, cz)) - _interp(u, knots_m, half_thickness_m) + r
        du = np.maximum(lo - u, u - hi) + r
        q = np.stack([dy, dz, du], axis=1)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0) - r

    return f


def box(half_extents_m: Sequence[float], rounding_m: float = 0.0) -> SDF:
    """Axis-aligned box centred at the origin, edges rounded by ``rounding_m``."""
    h = np.asarray(half_extents_m, float) - rounding_m

    def f(p: np.ndarray) -> np.ndarray:
        q = np.abs(p) - h
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) - rounding_m

    return f


def ellipsoid(radii_m: Sequence[float]) -> SDF:
    """Ellipsoid centred at the origin (Quilez's first-order distance bound)."""
    r = np.asarray(radii_m, float)

    def f(p: np.ndarray) -> np.ndarray:
        k0 = np.linalg.norm(p / r, axis=1)
        k1 = np.linalg.norm(p / (r * r), axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    return f


def shell(sdf: SDF, half_thickness_m: float) -> SDF:
    """The band ``|sdf| <= half_thickness_m``: a closed thin-walled version of a surface."""

    def f(p: np.ndarray) -> np.ndarray:
        return np.abs(sdf(p)) - half_thickness_m

    return f


def tube(points_m: np.ndarray, radius_m: float | Sequence[float]) -> SDF:
    """Union of capsules along the polyline ``points_m`` (M, 3), radius per point or constant."""
    pts = np.asarray(points_m, float)
    radii = np.broadcast_to(np.asarray(radius_m, float), (len(pts),))
    a, b = pts[:-1], pts[1:]
    ra, rb = radii[:-1], radii[1:]
    ab = b - a
    ab2 = np.maximum((ab * ab).sum(1), 1e-18)

    def f(p: np.ndarray) -> np.ndarray:
        best = np.full(len(p), np.inf)
        for i in range(len(a)):
            ap = p - a[i]
            t = np.clip(ap @ ab[i] / ab2[i], 0.0, 1.0)
            d = np.linalg.norm(ap - t[:, None] * ab[i], axis=1) - (ra[i] + t * (rb[i] - ra[i]))
            best = np.minimum(best, d)
        return best

    return f


def ring(major_radius_m: tuple[float, float], minor_radius_m: float) -> SDF:
    """Elliptical torus in the xy plane: a tube of radius ``minor_radius_m`` around the ellipse
    with semi-axes ``major_radius_m`` (first-order distance to the ellipse)."""
    r = np.asarray(major_radius_m, float)

    def f(p: np.ndarray) -> np.ndarray:
        q = p[:, :2]
        k0 = np.linalg.norm(q / r, axis=1)
        k1 = np.linalg.norm(q / (r * r), axis=1)
        in_plane = k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
        return np.hypot(in_plane, p[:, 2]) - minor_radius_m

    return f


# ---- meshing --------------------------------------------------------------------------------

# cube corners, bit index = dx + 2 dy + 4 dz, and the 12 cube edges as corner pairs
_CORNERS = np.array([(b & 1, b >> 1 & 1, b >> 2 & 1) for b in range(8)])
_CUBE_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                        if np.abs(_CORNERS[a] - _CORNERS[b]).sum() == 1])


def _manifold_patterns() -> np.ndarray:
    """(256,) bool: corner sign patterns whose inside corners and outside corners are each
    connected along cube edges. Surface nets make a disk in exactly these cells."""

    def connected(members: list[int]) -> bool:
        if len(members) <= 1:
            return True
        seen, todo = {members[0]}, [members[0]]
        while todo:
            a = todo.pop()
            for e in _CUBE_EDGES:
                for x, y in ((e[0], e[1]), (e[1], e[0])):
                    if x == a and y in members and y not in seen:
                        seen.add(y)
                        todo.append(y)
        return len(seen) == len(members)

    ok = np.zeros(256, dtype=bool)
    for pattern in range(256):
        inside = [c for c in range(8) if pattern >> c & 1]
        outside = [c for c in range(8) if not pattern >> c & 1]
        ok[pattern] = connected(inside) and connected(outside)
    return ok


_MANIFOLD_PATTERN = _manifold_patterns()


def _cell_patterns(neg: np.ndarray) -> np.ndarray:
    """(nx-1, ny-1, nz-1) uint8 sign pattern of every cell."""
    nx, ny, nz = neg.shape
    pattern = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.uint8)
    for bit, (dx, dy, dz) in enumerate(_CORNERS):
        pattern |= neg[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz].astype(np.uint8) << bit
    return pattern


def _remove_ambiguities(f: np.ndarray, max_rounds: int = 100) -> np.ndarray:
    """Move a few near-surface outside nodes inside until every cell has a manifold pattern.
    Only ever growing the solid (by less than a voxel, at thin tips, gaps and saddles), this ends."""
    f = f.copy()
    tiny = -1e-9 * float(np.abs(f).max())
    for _ in range(max_rounds):
        bad = np.argwhere(~_MANIFOLD_PATTERN[_cell_patterns(f < 0)])
        if len(bad) == 0:
            return f
        corner_idx = bad[:, None, :] + _CORNERS[None]  # (B, 8, 3)
        vals = f[corner_idx[..., 0], corner_idx[..., 1], corner_idx[..., 2]]
        pick = corner_idx[np.arange(len(bad)), np.argmin(np.where(vals >= 0, vals, np.inf), axis=1)]
        i, j, k = np.unique(pick, axis=0).T
        f[i, j, k] = tiny
    raise RuntimeError("could not make the sampled field manifold; use a finer voxel")


def surface_nets(values: np.ndarray, origin_m: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a sampled field ``values`` (nx, ny, nz) on a grid of spacing ``voxel_m``
    from ``origin_m``, by naive surface nets: one vertex per cell the surface crosses (the mean of
    its edge crossings), two triangles per crossed grid edge. Ambiguous cells are resolved first,
    so the result is a closed, outward-oriented 2-manifold when the field is positive on the grid
    boundary. Returns vertices (V, 3) float64 and faces (F, 3) int64."""
    f = _remove_ambiguities(np.where(values == 0.0, 1e-12, values).astype(np.float64))
    nx, ny, nz = f.shape
    cshape = (nx - 1, ny - 1, nz - 1)
    n_cells = int(np.prod(cshape))
    acc = np.zeros((n_cells, 3))
    count = np.zeros(n_cells)
    quads = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        f0, f1 = f[tuple(lo)], f[tuple(hi)]
        cross = (f0 < 0) != (f1 < 0)
        idx = np.argwhere(cross)  # edge start nodes
        t = f0[cross] / (f0[cross] - f1[cross])
        point = origin_m + voxel_m * idx.astype(np.float64)
        point[:, axis] += voxel_m * t
        # the four cells around the edge, counter-clockwise about +axis
        ring = []
        for db, dc in ((0, 0), (-1, 0), (-1, -1), (0, -1)):
            cell = idx.copy()
            cell[:, b] += db
            cell[:, c] += dc
            ring.append(np.ravel_multi_index(cell.T, cshape))
        ring = np.stack(ring, axis=1)  # (E, 4)
        for r in ring.T:
            np.add.at(acc, r, point)
            np.add.at(count, r, 1.0)
        outward_plus = (f0[cross] < 0)
        quads.append(np.where(outward_plus[:, None], ring, ring[:, ::-1]))
    quads = np.concatenate(quads)
    active = np.nonzero(count)[0]
    remap = np.full(n_cells, -1, dtype=np.int64)
    remap[active] = np.arange(len(active))
    vertices = acc[active] / count[active, None]
    q = remap[quads]
    # split each quad along its shorter diagonal
    d02 = np.linalg.norm(vertices[q[:, 0]] - vertices[q[:, 2]], axis=1)
    d13 = np.linalg.norm(vertices[q[:, 1]] - vertices[q[:, 3]], axis=1)
    split02 = d02 <= d13
    tris = np.concatenate([
        np.where(split02[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]]),
        np.where(split02[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]]),
    ])
    return vertices, tris.astype(np.int64)


def sample_grid(sdf: SDF, lo_m: np.ndarray, hi_m: np.ndarray, voxel_m: float, coarse: int = 4,
                margin: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate ``sdf`` on a grid covering [lo, hi] padded by two voxels, coarse to fine.

    The field is first sampled every ``coarse`` voxels; fine nodes are evaluated only where their
    nearest coarse node lies within ``margin`` times the coarse half-diagonal of the surface, and
    copy that coarse value elsewhere (same sign, far from the surface). This assumes ``|sdf|``
    overestimates the true distance by less than ``margin``. Returns (values (nx, ny, nz),
    origin (3,))."""
    origin = np.asarray(lo_m, float) - 2 * voxel_m
    n_cells = np.ceil((np.asarray(hi_m, float) + 2 * voxel_m - origin) / (voxel_m * coarse)).astype(int)
    shape = n_cells * coarse + 1

    def nodes(idx: tuple[np.ndarray, ...], step: float) -> np.ndarray:
        return origin + step * np.stack(idx, axis=-1).reshape(-1, 3)

    c_idx = np.meshgrid(*[np.arange(n + 1) for n in n_cells], indexing="ij")
    coarse_vals = sdf(nodes(tuple(c_idx), voxel_m * coarse)).reshape(n_cells + 1)
    nearest = [np.rint(np.arange(n) / coarse).astype(int) for n in shape]
    values = coarse_vals[np.ix_(*nearest)].copy()
    band = margin * 0.5 * coarse * voxel_m * np.sqrt(3.0)
    near = (np.abs(coarse_vals) <= band)[np.ix_(*nearest)]
    fine_idx = np.nonzero(near)
    values[fine_idx] = sdf(nodes(fine_idx, voxel_m))
    return values, origin
