"""Coarse regions of the object along its principal axis, with a geometric description each.

The object is cut into ``n`` slabs of equal length along the axis (paper Sec. 3.2.2 ii); slabs no
point falls in are left out, so fewer than ``n`` regions may come back. Parts found on the side of
the body (:mod:`services.perception.side_parts`) are regions of their own after the slabs, marked
``side``, and the slabs hold the rest of the points. Each region's numbers
(length, width, thickness, flatness, off-axis distance, surface curvature, colour) go into a short sentence the
reasoner reads next to the region's image crop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.perception.candidates import colour_name
from shared.wire.common import Region

#: Share of the points at each end of the axis that may lie beyond the end slabs' outer edges: a
#: few stray points (table pixels at the object's foot) must not stretch an end slab over air.
EDGE_TRIM = 0.005


def region_edges(axial_m: np.ndarray, n_regions: int, trim: float = EDGE_TRIM) -> np.ndarray:
    """(n_regions + 1,) slab boundaries spanning ``axial_m`` (N,) evenly between its ``trim`` and
    ``1 - trim`` quantiles (points beyond fall into the end slabs)."""
    lo, hi = np.quantile(axial_m, [trim, 1.0 - trim])
    return np.linspace(float(lo), float(hi), n_regions + 1)


def assign_regions(axial_m: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(N,) slab index in ``[0, len(edges) - 2]`` of each axial coordinate (ends included)."""
    return np.clip(np.searchsorted(edges, axial_m, side="right") - 1, 0, len(edges) - 2)


def _extent(values: np.ndarray) -> float:
    """Robust extent (2nd to 98th percentile) of ``values``."""
    return float(np.percentile(values, 98) - np.percentile(values, 2)) if len(values) > 1 else 0.0


def normal_coherence(normals: np.ndarray) -> float:
    """Length of the mean unit normal: 1 for a flat patch, lower the more the surface curves."""
    return float(np.linalg.norm(normals.mean(axis=0)))


def _surface_words(coherence: float) -> str:
    return "flat" if coherence >= 0.9 else "gently curved" if coherence >= 0.7 else "curved"


def describe(region: Region, n_regions: int, length_m: float, widest_m: float, coherence: float,
             n_slabs: int | None = None) -> str:
    """One sentence about ``region`` for the reasoner (centimetres and the ratios of the knowledge
    table: width relative to the widest region, flatness = thinner / wider cross-section extent);
    ``n_slabs`` of the ``n_regions`` are slabs along the axis (default all)."""
    cm = 100.0
    last = (n_regions if n_slabs is None else n_slabs) - 1
    where = ("on the side of the body, off the axis" if region.side else "one end" if region.index == 0
             else "the other end" if region.index == last else "middle")
    wide, thin = max(region.width_m, region.thickness_m), min(region.width_m, region.thickness_m)
    return (f"region {region.index + 1} of {n_regions} ({where}; {region.axial_start_m * cm:+.1f} to "
            f"{region.axial_end_m * cm:+.1f} cm along the {length_m * cm:.1f} cm axis): "
            f"{(region.axial_end_m - region.axial_start_m) * cm:.1f} cm long, "
            f"{region.width_m * cm:.1f} cm wide ({region.width_m / max(widest_m, 1e-6):.0%} of the widest), "
            f"{region.thickness_m * cm:.1f} cm thick (flatness {thin / max(wide, 1e-6):.2f}), "
            f"centre {region.off_axis_m * cm:.1f} cm off the axis, {_surface_words(coherence)} surface "
            f"(normal coherence {coherence:.2f}), {region.point_fraction:.0%} of the points, "
            f"{colour_name(region.mean_rgb)}")


@dataclass(frozen=True)
class RegionCut:
    """The non-empty ``regions``, slabs ordered along the axis then side parts (``index``
    renumbered 0..), the slab ``edges`` (n_regions + 1,) in metres along the axis from the
    centroid, and ``slabs``: the slab each region came from (``regions[i]`` is slab ``slabs[i]``;
    -1 for a side part)."""

    regions: list[Region]
    edges: np.ndarray
    slabs: list[int]


def build_regions(points_world: np.ndarray, normals_world: np.ndarray, colours: np.ndarray,
                  centroid: np.ndarray, axes: np.ndarray, n_regions: int,
                  side_parts: Sequence[np.ndarray] = ()) -> RegionCut:
    """Cut the cloud (N, 3) along ``axes[0]`` into ``n_regions`` slabs of equal length.

    ``centroid`` (3,) and ``axes`` (3, 3) are the cloud's PCA (rows: principal, second, third
    direction); regions run from the axis's negative end. ``side_parts``: point indices (M,) of
    each part on the side of the body; each becomes a ``side`` region and stays out of the slabs.
    Crops are not set here.
    """
    local = (points_world.astype(np.float64) - centroid) @ axes.T
    edges = region_edges(local[:, 0], n_regions)
    slab = assign_regions(local[:, 0], edges)
    taken = np.zeros(len(points_world), dtype=bool)
    sides = []
    for part in side_parts:
        own = np.setdiff1d(np.asarray(part, dtype=np.int64), np.flatnonzero(taken))
        if len(own):
            taken[own] = True
            sides.append(own)
    slab[taken] = -1
    n = len(points_world)
    slabs = [k for k in range(n_regions) if np.any(slab == k)]
    groups = [(np.flatnonzero(slab == k), float(edges[k]), float(edges[k + 1])) for k in slabs]
    groups += [(own, float(local[own, 0].min()), float(local[own, 0].max())) for own in sides]
    regions, coherences = [], []
    for index, (members, start, end) in enumerate(groups):
        centre = points_world[members].astype(np.float64).mean(axis=0)
        offset = centre - centroid
        off_axis = float(np.linalg.norm(offset - (offset @ axes[0]) * axes[0]))
        regions.append(Region(
            index=index, centre_world=centre, point_indices=members.astype(np.int32),
            axial_start_m=start, axial_end_m=end, width_m=_extent(local[members, 1]),
            thickness_m=_extent(local[members, 2]), off_axis_m=off_axis,
            point_fraction=len(members) / n, mean_rgb=[float(c) for c in colours[members].mean(axis=0)],
            side=index >= len(slabs)))
        coherences.append(normal_coherence(normals_world[members]))
    length_m = float(edges[-1] - edges[0])
    widest_m = max(r.width_m for r in regions)
    for region, coherence in zip(regions, coherences, strict=True):
        region.description = describe(region, len(regions), length_m, widest_m, coherence, len(slabs))
    return RegionCut(regions, edges, slabs + [-1] * len(sides))
