"""The procedural generator: invariants on every class, determinism, resting poses, the meshing kernel."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from database.shapes import (
    CLASSES,
    HELDOUT_CLASSES,
    SIZE_RANGE_M,
    TRAIN_CLASSES,
    LabelledMesh,
    check_mesh,
    generate,
    resting_pose,
)
from database.shapes import sdf as S
from database.shapes.mesh import volume_centroid
from tests.database.meshes import SEEDS, mesh_of

#: Part names per class: those of ../shared/data/README.md where the class exists there.
EXPECTED_PARTS = {
    "mug": ("body", "handle"), "hammer": ("handle", "head"), "pan": ("pan", "handle"),
    "knife": ("handle", "blade"), "screwdriver": ("handle", "shaft"), "scissors": ("handles", "blades"),
    "spoon": ("handle", "bowl"), "flashlight": ("body", "head"), "bottle": ("body", "neck_cap"),
    "spatula": ("handle", "blade"), "wrench": ("handle", "head"), "fork": ("handle", "tines"),
    "ladle": ("handle", "bowl"), "toothbrush": ("handle", "head"),
}


@pytest.fixture(scope="module")
def meshes() -> dict[str, LabelledMesh]:
    return {c: mesh_of(c) for c in CLASSES}


def test_class_lists():
    assert TRAIN_CLASSES == ("mug", "hammer", "pan", "knife", "screwdriver", "scissors", "spoon", "flashlight")
    assert set(CLASSES) == set(TRAIN_CLASSES) | set(HELDOUT_CLASSES) | {"bottle"}
    assert not set(TRAIN_CLASSES) & set(HELDOUT_CLASSES)
    assert set(EXPECTED_PARTS) == set(CLASSES) == set(SIZE_RANGE_M)


@pytest.mark.parametrize("object_class", CLASSES)
def test_generator_invariants(meshes, object_class):
    m = meshes[object_class]
    assert m.object_class == object_class
    assert m.part_names == EXPECTED_PARTS[object_class]
    assert m.vertices.dtype == np.float64 and m.vertices.shape[1] == 3
    assert m.faces.dtype == np.int64 and m.faces.shape[1] == 3
    assert m.part_labels.dtype == np.int64 and m.part_labels.shape == (len(m.vertices),)
    assert 1000 <= len(m.vertices) <= 5000
    # labels cover every vertex, every part is a real region
    assert m.part_labels.min() >= 0 and m.part_labels.max() < len(m.part_names)
    counts = np.bincount(m.part_labels, minlength=len(m.part_names))
    assert np.all(counts >= 0.03 * len(m.vertices)), m.part_vertex_counts()
    # one closed, oriented 2-manifold solid without degenerate triangles
    check = m.check()
    assert check.closed_manifold, check
    assert check.genus >= 0
    a, b, c = (m.vertices[m.faces[:, k]] for k in range(3))
    assert np.einsum("ij,ij->", a, np.cross(b, c)) > 0  # outward: positive enclosed volume
    # canonical frame: centred at the bounding-box centre, realistic size
    np.testing.assert_allclose((m.vertices.max(0) + m.vertices.min(0)) / 2, 0.0, atol=1e-9)
    lo, hi = SIZE_RANGE_M[object_class]
    assert lo <= m.extents_m.max() <= hi, m.extents_m
    assert m.extents_m.min() >= 0.006  # nothing paper-thin


@pytest.mark.parametrize("object_class", ["mug", "scissors"])
def test_known_topology(meshes, object_class):
    # a mug handle is one loop; scissors have at least the two finger loops
    genus = meshes[object_class].check().genus
    assert genus == 1 if object_class == "mug" else genus >= 2


def test_long_axis_and_up(meshes):
    for c, m in meshes.items():
        ext = m.extents_m
        if c in ("mug", "bottle"):
            assert c == "mug" or ext[2] == ext.max()
        else:
            assert ext[0] == ext.max(), (c, ext)


def test_working_end_at_plus_x(meshes):
    for c in ("hammer", "knife", "screwdriver", "spoon", "fork", "spatula", "toothbrush", "pan", "ladle"):
        m = meshes[c]
        centres = [m.vertices[m.part_labels == k, 0].mean() for k in range(len(m.part_names))]
        grip = m.part_names.index("handle")
        assert centres[grip] < centres[1 - grip], c


def test_deterministic_from_seed():
    a, b = mesh_of("toothbrush"), generate("toothbrush", SEEDS["toothbrush"])
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.part_labels, b.part_labels)


def test_seeds_vary_the_shape():
    a, b = mesh_of("wrench"), generate("wrench", SEEDS["wrench"] + 1)
    assert a.params != b.params
    assert not np.allclose(a.extents_m, b.extents_m, atol=1e-3)


def test_unknown_class_is_refused():
    with pytest.raises(ValueError, match="unknown object class"):
        generate("teapot", 0)


def test_resting_pose_is_stable(meshes):
    for c, m in meshes.items():
        T = resting_pose(m)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        v = m.vertices @ T[:3, :3].T + T[:3, 3]
        assert abs(v[:, 2].min()) < 1e-9
        com = volume_centroid(v, m.faces)
        contact = v[v[:, 2] < 1e-4, :2]
        assert len(contact) >= 3, c
        hull = ConvexHull(contact)
        assert np.all(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2] <= 1e-4), c


def test_cotan_laplacian_is_well_formed(meshes):
    pp3d = pytest.importorskip("potpourri3d")
    m = meshes["mug"]
    L = pp3d.cotan_laplacian(m.vertices, m.faces)
    assert np.all(np.isfinite(L.data))
    np.testing.assert_allclose(np.asarray(L.sum(1)).ravel(), 0.0, atol=1e-8)
    assert np.all(L.diagonal() > 0)


# ---- meshing kernel on known answers ----


def test_surface_nets_sphere():
    r = 0.05
    vals, origin = S.sample_grid(lambda p: np.linalg.norm(p, axis=1) - r,
                                 np.full(3, -r), np.full(3, r), 0.004)
    v, f = S.surface_nets(vals, origin, 0.004)
    check = check_mesh(v, f)
    assert check.closed_manifold and check.genus == 0
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), r, atol=0.004)


def test_surface_nets_torus_and_thin_plate():
    torus = S.ring((0.04, 0.03), 0.01)
    vals, origin = S.sample_grid(torus, np.array([-0.05, -0.04, -0.01]), np.array([0.05, 0.04, 0.01]), 0.002)
    v, f = S.surface_nets(vals, origin, 0.002)
    assert check_mesh(v, f).genus == 1
    plate = S.plate([0.0, 0.1], [0.01, 0.01], [0.0015, 0.0015])
    vals, origin = S.sample_grid(plate, np.array([0, -0.01, -0.0015]), np.array([0.1, 0.01, 0.0015]), 0.0008)
    v, f = S.surface_nets(vals, origin, 0.0008)
    check = check_mesh(v, f)
    assert check.closed_manifold and check.genus == 0
    assert np.abs(v[:, 2]).max() < 0.0015 + 0.0008


def test_check_mesh_spots_defects():
    tet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tet_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert check_mesh(tet_v, tet_f).closed_manifold
    assert not check_mesh(tet_v, tet_f[:3]).watertight  # open
    flipped = tet_f.copy()
    flipped[0] = flipped[0, ::-1]
    assert not check_mesh(tet_v, flipped).watertight  # inconsistent orientation
    # two tetrahedra sharing one vertex: watertight edges, but a non-manifold vertex
    bow_v = np.vstack([tet_v, tet_v[1:] * -1])  # the mirror image reverses the orientation
    mirrored = np.where(tet_f > 0, tet_f + 3, 0)[:, ::-1]
    bow_f = np.vstack([tet_f, mirrored])
    check = check_mesh(bow_v, bow_f)
    assert check.watertight and not check.vertex_manifold
