"""Procedural household-tool meshes with per-vertex part labels, deterministic from a seed.

``generate(object_class, seed)`` returns a closed, oriented, manifold triangle mesh of 1,000-5,000
vertices (a surface of one connected solid, clean enough for cotangent Laplacians) with one part
label per vertex.

How a mesh is made: the class blueprint (:mod:`database.shapes.classes`) draws proportions,
curvature, handle shape and thickness from the seed and describes each part as a signed-distance
field; the smooth union of the parts is sampled on a grid and meshed by marching tetrahedra
(:mod:`database.shapes.sdf`), decimated with quadric edge collapse, evened out by Delaunay edge flips and tangential
relaxation on the exact surface, and each vertex takes the label
of the nearest part.

Canonical object frame (metres):

* the origin is the centre of the axis-aligned bounding box;
* elongated tools (everything but mug and bottle) have their long axis along x, the grip end at
  -x and the working end (head, blade, shaft, bowl, tines, dish, blades) at +x, lie flat with +z
  up and their flat side (blade plane, scissors plane, pan rim) parallel to xy;
* mug and bottle stand upright: the body axis is z, up = +z; the mug handle points to +x.

``resting_pose(mesh)`` gives the ``T_table_object`` that puts the object stably on a table with
surface z = 0 (for the canonical frames above a small tilt at most).
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass, field

import numpy as np

from database.shapes import mesh as _mesh
from database.shapes.classes import BUILDERS
from database.shapes.mesh import MeshCheck, check_mesh

log = logging.getLogger(__name__)

#: Bumped whenever a (class, seed) pair would give a different mesh: key caches on it.
GENERATOR_VERSION = 3

#: The paper's eight training classes.
TRAIN_CLASSES: tuple[str, ...] = ("mug", "hammer", "pan", "knife", "screwdriver", "scissors", "spoon", "flashlight")
#: Classes kept out of training, to test generalisation.
HELDOUT_CLASSES: tuple[str, ...] = ("spatula", "wrench", "fork", "ladle", "toothbrush")
#: Every class the generator makes (bottle is an exemplar class, neither train nor held out).
CLASSES: tuple[str, ...] = (*TRAIN_CLASSES, "bottle", *HELDOUT_CLASSES)

#: Range (min, max) of the largest bounding-box extent per class, metres, as real objects measure.
SIZE_RANGE_M: dict[str, tuple[float, float]] = {
    "mug": (0.08, 0.16), "hammer": (0.24, 0.36), "pan": (0.30, 0.55), "knife": (0.19, 0.34),
    "screwdriver": (0.14, 0.28), "scissors": (0.13, 0.24), "spoon": (0.13, 0.21),
    "flashlight": (0.10, 0.23), "bottle": (0.17, 0.30), "spatula": (0.22, 0.34),
    "wrench": (0.12, 0.29), "fork": (0.15, 0.23), "ladle": (0.23, 0.36), "toothbrush": (0.15, 0.20),
}

_VERTEX_TARGET = (1800, 4200)


@dataclass
class LabelledMesh:
    """A triangle mesh with a part label per vertex.

    ``vertices`` (V, 3) float64 metres in the canonical frame; ``faces`` (F, 3) int64, outward
    (counter-clockwise seen from outside); ``part_labels`` (V,) int64 indexing ``part_names``.
    ``params`` are the drawn proportions (metres, flags as 0/1), for reference.
    """

    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    part_names: tuple[str, ...]
    object_class: str
    seed: int = 0
    params: dict[str, float] = field(default_factory=dict)

    @property
    def extents_m(self) -> np.ndarray:
        """(3,) bounding-box size along x, y, z."""
        return self.vertices.max(0) - self.vertices.min(0)

    def part_vertex_counts(self) -> dict[str, int]:
        counts = np.bincount(self.part_labels, minlength=len(self.part_names))
        return {name: int(n) for name, n in zip(self.part_names, counts, strict=True)}

    def check(self) -> MeshCheck:
        return check_mesh(self.vertices, self.faces)


def _rng(object_class: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(object_class.encode()), int(seed) & 0xFFFFFFFF])


def generate(object_class: str, seed: int) -> LabelledMesh:
    """A new mesh of ``object_class`` (one of :data:`CLASSES`), the same for the same ``seed``."""
    if object_class not in BUILDERS:
        raise ValueError(f"unknown object class {object_class!r}; known: {', '.join(CLASSES)}")
    from database.shapes.sdf import sample_grid, surface_nets

    rng = _rng(object_class, seed)
    bp = BUILDERS[object_class](rng)
    values, origin = sample_grid(bp.whole(), np.array(bp.lo_m), np.array(bp.hi_m), bp.voxel_m)
    v, f = surface_nets(values, origin, bp.voxel_m)
    v, f = _mesh.largest_component(v, f)
    target_v = int(rng.integers(*_VERTEX_TARGET))
    genus = (2 - (len(v) - len(f) * 3 // 2 + len(f))) // 2
    v, f = _mesh.decimate(v, f, 2 * target_v + 4 * (genus - 1))
    solid = bp.whole()
    for _ in range(3):  # even out the triangles QEM leaves long and thin
        f = _mesh.delaunay_flips(v, f)
        v = _mesh.relax(v, f, solid, step_m=bp.voxel_m / 2, iterations=3)
    labels = np.argmin(np.stack([part(v) for part in bp.parts]), axis=0).astype(np.int64)
    v = v - (v.max(0) + v.min(0)) / 2
    log.debug("generated %s seed %d: %d vertices, %d faces", object_class, seed, len(v), len(f))
    return LabelledMesh(v, f, labels, bp.part_names, object_class, int(seed), bp.params)


def resting_pose(mesh: LabelledMesh) -> np.ndarray:
    """(4, 4) ``T_table_object`` putting ``mesh`` stably on a table whose surface is z = 0."""
    return _mesh.resting_pose(mesh.vertices, mesh.faces)


__all__ = [
    "CLASSES", "GENERATOR_VERSION", "HELDOUT_CLASSES", "SIZE_RANGE_M", "TRAIN_CLASSES", "LabelledMesh", "MeshCheck",
    "check_mesh", "generate", "resting_pose",
]
