"""Parts on the side of a standing body of revolution: a mug's or a pitcher's handle, a spout.

Slabs along the principal axis name the parts of a tool whose parts follow each other along it
(handle then head). A part attached to the side of a standing vessel is not such a slab: every
slab through it holds the body's wall too. Here the body is modelled as a surface of revolution
about the table normal: a circle fitted to the cloud's footprint (trimmed algebraic fit) gives the
body's axis, the body's radius at each height is the median over angular sectors of the farthest
point of the sector (a part on the side fills only a few sectors). Points farther out than that
radius by a margin are grouped into 3-D clusters, clusters in the same angular sector are one part
(a thin handle seen through depth holes comes in pieces), and a group is a side part when it is
large enough, narrow in angle and sticks out far enough. The model applies only where most of the
cloud lies on such a surface, seen round a wide enough arc (tools lying on the table do not).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.perception.clusters import label_clusters

#: Height slices of the radius profile and the width of its angular sectors.
N_SLICES = 10
SECTOR_DEG = 15.0
#: A point lies on the body when its radius is within this share of the body's radius of the profile.
BODY_BAND = 0.15
#: The body model applies when this share of the points lies on it, seen round at least this arc,
#: and the body stands at least this many radii tall (a vessel; a pan's flat dish is cut along the
#: table, its handle one of the slabs).
MIN_ON_BODY = 0.6
MIN_ARC_DEG = 180.0
MIN_HEIGHT_RADII = 1.0
#: A point is outside the body beyond this share of the body's radius (at least MIN_MARGIN_M).
OUTSIDE_MARGIN = 0.12
MIN_MARGIN_M = 0.004
#: Voxel edge of the clusters of outside points, and the angular slack joining two of them.
CLUSTER_VOXEL_M = 0.008
JOIN_SLACK_DEG = 10.0
#: A side part holds at least this share of the cloud (and MIN_POINTS; smaller clusters are stray
#: pixels), the central 80 % of it spans at most this arc around the axis, its outer points (90th
#: percentile) stand this share of the radius out and its inner ones (10th) at most MAX_GAP out
#: (it is attached to the body, not a stray piece of the table beside it).
MIN_SHARE = 0.02
MIN_POINTS = 20
MAX_ARC_DEG = 90.0
MIN_PROTRUSION = 0.3
MAX_GAP = 1.0
#: Within a side part's arc, points this share of the radius outside the body join it (its roots).
ROOT_MARGIN = 0.04


@dataclass(frozen=True)
class BodyOfRevolution:
    """The body's ``axis_point`` (3,) on the table normal ``up`` (3,), its mean ``radius_m`` and
    ``height_m``, the share of points ``on_body`` and the ``arc_deg`` they are seen round;
    ``side_parts``: indices (M,) of each side part's points (largest first)."""

    axis_point: np.ndarray
    up: np.ndarray
    radius_m: float
    height_m: float
    on_body: float
    arc_deg: float
    side_parts: list[np.ndarray] = field(default_factory=list)

    @property
    def applies(self) -> bool:
        return (self.on_body >= MIN_ON_BODY and self.arc_deg >= MIN_ARC_DEG
                and self.height_m >= MIN_HEIGHT_RADII * self.radius_m)


def fit_circle(uv: np.ndarray, iterations: int = 8, keep: float = 0.7) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius of the circle through most of ``uv`` (N, 2): the algebraic (Kasa)
    least-squares fit, refitted on the ``keep`` share of points nearest the last circle."""
    chosen = np.ones(len(uv), dtype=bool)
    centre, radius = uv.mean(axis=0), 0.0
    for _ in range(iterations):
        u, v = uv[chosen, 0], uv[chosen, 1]
        a = np.stack([u, v, np.ones_like(u)], axis=1)
        sol = np.linalg.lstsq(a, u * u + v * v, rcond=None)[0]
        centre = sol[:2] / 2
        radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
        residual = np.abs(np.linalg.norm(uv - centre, axis=1) - radius)
        chosen = residual <= np.quantile(residual, keep)
    return centre, radius


def arc_of(angles: np.ndarray, share: float = 0.8) -> tuple[float, float]:
    """``(start, span)`` in radians of the arc about the circular mean of ``angles`` (N,) that holds
    their central ``share`` (a few stray points do not widen a part)."""
    mean = float(np.angle(np.exp(1j * np.asarray(angles)).mean()))
    lo, hi = np.quantile(np.angle(np.exp(1j * (np.asarray(angles) - mean))), [(1 - share) / 2, (1 + share) / 2])
    return float(np.mod(mean + lo, 2 * np.pi)), float(hi - lo)


def _in_arc(angles: np.ndarray, start: float, span: float, slack: float = 0.0) -> np.ndarray:
    return np.mod(angles - start + slack, 2 * np.pi) <= span + 2 * slack


def radius_profile(radius: np.ndarray, angle: np.ndarray, height: np.ndarray) -> np.ndarray:
    """(N,) the body's radius at each point's height: per slice (:data:`N_SLICES`), the median over
    the occupied angular sectors of each sector's largest radius."""
    lo, hi = np.quantile(height, [0.005, 0.995])
    edges = np.linspace(lo, hi, N_SLICES + 1)
    slices = np.clip(np.searchsorted(edges, height, side="right") - 1, 0, N_SLICES - 1)
    sectors = np.floor(np.mod(angle, 2 * np.pi) / np.radians(SECTOR_DEG)).astype(np.int64)
    overall = float(np.median(radius))
    profile = np.full(N_SLICES, overall)
    for k in range(N_SLICES):
        inside = slices == k
        if inside.sum() < 5:
            continue
        keys, r = sectors[inside], radius[inside]
        order = np.lexsort((r, keys))
        last = np.flatnonzero(np.diff(np.append(keys[order], -1)) != 0)
        profile[k] = float(np.median(r[order][last]))  # each sector's largest radius
    return profile[slices]


def side_parts(points: np.ndarray, up: np.ndarray, offset_m: float) -> BodyOfRevolution:
    """The body of revolution of ``points`` (N, 3) standing on the table ``up · p = offset_m`` and
    the parts on its side (none where the model does not apply)."""
    p = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    height = p @ up - offset_m
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    uv = np.stack([p @ e1, p @ e2], axis=1)
    centre, radius_m = fit_circle(uv)
    axis_point = centre[0] * e1 + centre[1] * e2 + offset_m * up
    radius = np.linalg.norm(uv - centre, axis=1)
    angle = np.arctan2(uv[:, 1] - centre[1], uv[:, 0] - centre[0])
    body_radius = radius_profile(radius, angle, height)
    on_body = np.abs(radius - body_radius) < BODY_BAND * radius_m
    sectors = np.floor(np.mod(angle[on_body], 2 * np.pi) / np.radians(SECTOR_DEG))
    body = BodyOfRevolution(axis_point, up, radius_m, float(np.quantile(height, 0.98)), float(on_body.mean()),
                            float(len(np.unique(sectors)) * SECTOR_DEG))
    if not body.applies:
        return body
    outside = np.flatnonzero(radius > body_radius + max(MIN_MARGIN_M, OUTSIDE_MARGIN * radius_m))
    if len(outside) == 0:
        return body
    labels = label_clusters(p[outside], CLUSTER_VOXEL_M, min_points=MIN_POINTS)  # smaller: stray pixels
    groups: list[np.ndarray] = []
    for k in range(int(labels.max()) + 1):
        members = outside[labels == k]
        for g, group in enumerate(groups):
            start, span = arc_of(angle[group])
            joined = np.concatenate([group, members])
            if (_in_arc(angle[members], start, span, np.radians(JOIN_SLACK_DEG)).any()
                    and np.degrees(arc_of(angle[joined])[1]) <= MAX_ARC_DEG):
                groups[g] = joined
                break
        else:
            groups.append(members)
    for group in groups:
        start, span = arc_of(angle[group])
        out_m = radius[group] - body_radius[group]
        protrusion, innermost = (float(q) / radius_m for q in np.quantile(out_m, [0.9, 0.1]))
        if (len(group) >= max(MIN_POINTS, MIN_SHARE * len(p)) and np.degrees(span) <= MAX_ARC_DEG
                and protrusion >= MIN_PROTRUSION and innermost <= MAX_GAP):
            roots = _in_arc(angle, start, span) & (radius > body_radius + ROOT_MARGIN * radius_m)
            body.side_parts.append(np.union1d(group, np.flatnonzero(roots)))
    body.side_parts.sort(key=len, reverse=True)
    return body
