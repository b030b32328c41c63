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


def health_request() -> Callable[[int], object]:
    from shared.wire.common import HealthRequest

    return lambda i: HealthRequest()


FACTORIES: dict[tuple[str, str], Callable[[], Callable[[int], object]]] = {
    ("llm-reasoner", "task"): reasoner_task,
    ("grasp-planner", "plan_grasp"): planner_grasp,
    **{(s, "health"): health_request for s in SERVICES},
}
