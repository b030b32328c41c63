"""Segmentation quality on rendered scenes with ground truth (``database.render``).

``python -m services.perception.evaluate [seeds]`` prints, as JSON, the mask precision and recall
of the ``depth`` segmenter on single-object scenes of every procedural class, and how often the
queried object is picked in three-object scenes (and how often the pick is flagged ambiguous).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from shared.scene import Scene

#: Classes of the procedural generator (``database.shapes.CLASSES``) evaluated by default.
SINGLE_CLASSES = ("mug", "hammer", "pan", "knife", "screwdriver", "scissors", "spoon", "flashlight", "bottle",
                  "spatula", "wrench", "fork", "ladle", "toothbrush")
#: A pick is right when its mask overlaps the queried object's this well (precision and recall).
RIGHT_PICK = 0.9
#: Three-object scenes whose objects come closer than this are skipped (they merge in 3-D).
MIN_GAP_M = 0.02


def _precision_recall(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = float((predicted & truth).sum())
    return tp / max(float(predicted.sum()), 1.0), tp / max(float(truth.sum()), 1.0)


def evaluate(seeds: range = range(10, 13), several_scenes: int = 14, classes: tuple[str, ...] = SINGLE_CLASSES,
             single_scene: Callable[[str, int], Scene] | None = None) -> dict[str, Any]:
    """Single-object mask precision/recall per class of ``classes`` over ``seeds``, and the pick
    rate over ``several_scenes`` three-object scenes (three of the first nine classes, drawn with
    a fixed seed). ``single_scene(class, seed)`` renders a single-object scene (default
    ``database.render.random_scene``)."""
    from scipy.spatial import cKDTree

    from database.render import place_on_table, random_scene, render, sample_camera_pose
    from database.shapes import generate
    from services.perception.errors import PerceptionError
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.scene import scene_to_frame
    from shared.wire.perception import SegmentRequest

    settings = PerceptionSettings()
    depth = create("depth", settings)

    def segment(scene, name: str):
        frame = scene_to_frame(scene).model_copy(update={"mask": None})
        return segment_frame(frame, SegmentRequest(object_name=name, with_crops=False), depth, settings)

    single = []
    for object_class in classes:
        for seed in seeds:
            scene = single_scene(object_class, seed) if single_scene else random_scene([object_class], seed)
            try:
                p, r = _precision_recall(segment(scene, object_class).mask, scene.instance_ids == 1)
            except PerceptionError as exc:
                p, r = 0.0, 0.0
                print(f"{object_class} seed {seed}: {exc}", file=sys.stderr)
            single.append({"class": object_class, "seed": seed, "precision": round(p, 4), "recall": round(r, 4)})
    precision = np.array([s["precision"] for s in single])
    recall = np.array([s["recall"] for s in single])

    rng = np.random.default_rng(5)
    meshes: dict[str, Any] = {}
    picks = {"queries": 0, "right": 0, "ambiguous": 0, "wrong_and_not_flagged": 0, "scenes_skipped": 0}
    for seed in range(several_scenes):
        trio = [str(c) for c in rng.choice(SINGLE_CLASSES[:9], 3, replace=False)]
        mesh_list = [meshes.setdefault(c, generate(c, 1)) for c in trio]
        place_rng = np.random.default_rng([seed, 7])
        placed = place_on_table(mesh_list, place_rng)
        world = [m.vertices @ o.T_world_object[:3, :3].T + o.T_world_object[:3, 3] for m, o in zip(mesh_list, placed,
                                                                                                    strict=True)]
        if min(cKDTree(world[i]).query(world[j])[0].min() for i in range(3) for j in range(i + 1, 3)) < MIN_GAP_M:
            picks["scenes_skipped"] += 1
            continue
        target = np.mean([o.T_world_object[:3, 3] for o in placed], axis=0)
        target[2] = 0.02
        scene = render(placed, sample_camera_pose(place_rng, target), seed=seed)
        for k, name in enumerate(trio, start=1):
            try:
                reply = segment(scene, name)
            except PerceptionError:
                continue
            p, r = _precision_recall(reply.mask, scene.instance_ids == k)
            right = p >= RIGHT_PICK and r >= RIGHT_PICK
            picks["queries"] += 1
            picks["right"] += right
            picks["ambiguous"] += reply.choice_ambiguous
            picks["wrong_and_not_flagged"] += not right and not reply.choice_ambiguous
    return {
        "single_object": {"scenes": len(single), "precision_mean": round(float(precision.mean()), 4),
                          "precision_min": round(float(precision.min()), 4),
                          "recall_mean": round(float(recall.mean()), 4), "recall_min": round(float(recall.min()), 4),
                          "both_at_least_0.95": int(((precision >= 0.95) & (recall >= 0.95)).sum()),
                          "per_scene": single},
        "three_objects": picks,
    }


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    print(json.dumps(evaluate(range(10, 10 + n)), indent=1))
