"""Test meshes shared by the tests of this folder."""

from __future__ import annotations

import functools

from database.shapes import CLASSES, LabelledMesh, generate

#: One shape seed per class, shared by every test of this folder so each mesh is made once.
SEEDS = {c: 11 + i for i, c in enumerate(CLASSES)}


@functools.cache
def mesh_of(object_class: str) -> LabelledMesh:
    """The test mesh of a class (generated once per session; treat it as read-only)."""
    return generate(object_class, SEEDS[object_class])
