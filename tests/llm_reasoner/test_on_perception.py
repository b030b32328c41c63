"""Offline part localisation on the regions perception makes of rendered procedural tools.

Ground truth: each region takes the majority part label of its points (nearest mesh vertex)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from database.knowledge import load_knowledge
from database.shapes import generate, resting_pose
from services.llm_reasoner.providers.offline import localise_parts
from shared.wire.reasoner import LocaliseRequest


def perceived_regions(object_class: str, seed: int):
    """Perception's reply for one rendered view of a generated mesh, and each region's true part."""
    import open3d as o3d

    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.wire.perception import SegmentRequest
    from tests.perception.scenes import look_at, render

    rng = np.random.default_rng(seed)
    mesh = generate(object_class, seed)
    T = resting_pose(mesh)
    yaw = rng.uniform(0, 2 * np.pi)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    vertices = (mesh.vertices @ T[:3, :3].T + T[:3, 3]) @ Rz.T
    o3d_mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(mesh.faces))
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(0.6, 1.0)
    eye = 0.6 * np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    rendered = render([(o3d_mesh, (0.8, 0.3, 0.2))], look_at(tuple(eye)), seed=seed)
    frame = rendered.frame.model_copy(update={"mask": rendered.object_mask(0)})
    settings = PerceptionSettings()
    reply = segment_frame(frame, SegmentRequest(frame=frame, object_name=object_class, n_regions=6, with_crops=False),
                          create("mask", settings), settings)
    _, nearest = cKDTree(vertices).query(np.asarray(reply.points_world))
    point_parts = mesh.part_labels[nearest]
    truth = {r.index: mesh.part_names[np.bincount(point_parts[r.point_indices]).argmax()] for r in reply.regions}
    return reply, truth


@pytest.mark.parametrize("object_class", ["hammer", "spoon", "screwdriver", "pan"])
def test_offline_localisation_on_perceived_regions(object_class):
    table = load_knowledge()[0]
    reply, truth = perceived_regions(object_class, seed=1)
    answer = localise_parts(table, LocaliseRequest(object_name=object_class, regions=reply.regions,
                                                   object_length_m=reply.length_m))
    axial = table.objects[object_class].part_names
    correct = [table.canonical_part(truth[lab.region_index], axial) == lab.part for lab in answer.labels]
    assert np.mean(correct) >= 0.8, [(truth[lab.region_index], lab.part) for lab in answer.labels]
