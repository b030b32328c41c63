"""Synthetic valid requests per service method, for ``loadtest`` and ``bench``: built from the
bundled scenes, the procedural shapes and the exemplar library, never from downloads."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from shared.channels import SERVICES

TASK_PAIRS = [("spoon", "stir the soup"), ("screwdriver", "hammer a nail"), ("mug", "drink"),
              ("knife", "cut bread"), ("pan", "cook an egg"), ("hammer", "hammer a nail"),
              ("scissors", "cut paper"), ("bottle", "pour water")]


def reasoner_task() -> Callable[[int], object]:
    from shared.wire.reasoner import TaskRequest

    return lambda i: TaskRequest(object_name=TASK_PAIRS[i % len(TASK_PAIRS)][0],
                                 task_text=TASK_PAIRS[i % len(TASK_PAIRS)][1])


def planner_grasp() -> Callable[[int], object]:
    from services.grasp_planner.synthetic import cylinder_cloud
    from shared.wire.planner import PlanGraspRequest

    def make(i: int) -> object:
        cloud = cylinder_cloud(0.02, 0.15, n_points=3000, seed=i)
        n = len(cloud.points)
        heat = np.clip((cloud.points[:, 2] - 0.075) / 0.075, 0, 1).astype(np.float32)  # top half is the person's
        return PlanGraspRequest(points=cloud.points, normals=cloud.normals, human_heat=heat,
                                human_area=heat > 0.5, camera_position=cloud.camera_position, seed=i,
                                max_candidates=min(2000, 4 * n))

    return make


def _bundled_frame(name: str):
    from database.scenes import bundled_scene
    from shared.scene import load_scene, scene_to_frame

    path, target, task = bundled_scene(name)
    scene = load_scene(path)
    return scene, scene_to_frame(scene), target, task


def perception_segment() -> Callable[[int], object]:
    from shared.wire.perception import SegmentRequest

    frames = [_bundled_frame(name) for name in ("mug_table", "hammer_table", "screwdriver_table")]
    return lambda i: SegmentRequest(frame=frames[i % len(frames)][1], object_name=frames[i % len(frames)][2],
                                    task_text=frames[i % len(frames)][3])


def transfer_transfer() -> Callable[[int], object]:
    """The hammer of a bundled scene as perception sees it, onto the hammer-hammer exemplar, with its
    part centres from the scene's ground truth (what part localisation would give)."""
    from services.perception.pipeline import segment_frame
    from services.perception.segmenters import create
    from services.perception.settings import PerceptionSettings
    from shared.wire.common import PartPair
    from shared.wire.perception import SegmentRequest
    from shared.wire.transfer import TransferRequest

    scene, frame, target, task = _bundled_frame("hammer_table")
    settings = PerceptionSettings()
    seg = segment_frame(frame, SegmentRequest(object_name=target, task_text=task), create("depth", settings),
                        settings)
    part_names = scene.objects[0].part_names
    part = scene.part_ids.reshape(-1)[np.asarray(seg.pixel_index)]
    points = np.asarray(seg.points_world)
    centres = {name: points[part == k].mean(0).astype(np.float64) for k, name in enumerate(part_names)
               if (part == k).any()}
    mapping = [PartPair(query_part=name, exemplar_part=name) for name in centres]
    return lambda i: TransferRequest(points=seg.points_world, normals=seg.normals_world,
                                     camera_position=seg.camera_position_world, exemplar_id="hammer-hammer",
                                     part_mapping=mapping, query_part_centres=centres)


def health_request() -> Callable[[int], object]:
    from shared.wire.common import HealthRequest

    return lambda i: HealthRequest()


FACTORIES: dict[tuple[str, str], Callable[[], Callable[[int], object]]] = {
    ("perception", "segment"): perception_segment,
    ("transfer", "transfer"): transfer_transfer,
    ("llm-reasoner", "task"): reasoner_task,
    ("grasp-planner", "plan_grasp"): planner_grasp,
    **{(s, "health"): health_request for s in SERVICES},
}
