"""Offline part localisation on the regions perception makes of rendered procedural tools
(``database.render`` scenes, perception's ``mask`` segmenter).

Ground truth: each perceived point takes the part of the nearest ground-truth pixel point; each
region the majority part of its points."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from database.knowledge import load_knowledge
from database.render import random_scene
from services.llm_reasoner.providers.offline import localise_parts
from shared.scene import scene_to_frame
from shared.wire.reasoner import LocaliseRequest


def perceived_regions(object_class: str, seed: int):
    """Perception's reply for one rendered scene of a generated tool, and each region's true part."""
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.wire.perception import SegmentRequest

    scene = random_scene([object_class], seed)
    frame = scene_to_frame(scene)
    settings = PerceptionSettings()
    reply = segment_frame(frame, SegmentRequest(frame=frame, object_name=object_class, n_regions=6, with_crops=False),
                          create("mask", settings), settings)
    pixels = scene.mask & scene.valid_depth()
    _, nearest = cKDTree(scene.points_world(pixels)).query(np.asarray(reply.points_world))
    point_parts = scene.part_ids[pixels][nearest]
    names = scene.objects[0].part_names
    truth = {r.index: names[np.bincount(point_parts[r.point_indices]).argmax()] for r in reply.regions}
    return reply, truth


@pytest.mark.parametrize("object_class", ["hammer", "spoon", "screwdriver", "bottle"])
def test_offline_localisation_on_perceived_regions(object_class):
    table = load_knowledge()[0]
    reply, truth = perceived_regions(object_class, seed=1)
    answer = localise_parts(table, LocaliseRequest(object_name=object_class, regions=reply.regions,
                                                   object_length_m=reply.length_m))
    axial = table.objects[object_class].part_names
    correct = [table.canonical_part(truth[lab.region_index], axial) == lab.part for lab in answer.labels]
    assert np.mean(correct) >= 0.8, [(truth[lab.region_index], lab.part) for lab in answer.labels]
