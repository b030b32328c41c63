from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.frames import ObservedScene
from services.grasp_planner.kinematics import PandaKinematics
from services.grasp_planner.planning import GraspQuery, PlannerConfig, plan_grasps
from services.grasp_planner.scorers import AnalyticScorer

TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)


def scene_of(cloud, obstacles=None, table=TABLE) -> ObservedScene:
    return ObservedScene(cloud.points.astype(float), cloud.normals.astype(float), cloud.camera_position,
                         np.zeros((0, 3)) if obstacles is None else obstacles,
                         None if table is None else table[0], 0.0 if table is None else table[1])


def plan_without_human(cloud, scorer, kin, config: PlannerConfig | None = None):
    n = len(cloud.points)
    return plan_grasps(GraspQuery(cloud.points, cloud.normals, np.zeros(n, np.float32), np.zeros(n, bool),
                                  cloud.camera_position, table=TABLE), scorer=scorer, kin=kin,
                       config=config or PlannerConfig())


@pytest.fixture(scope="session")
def kin() -> PandaKinematics:
    return PandaKinematics()


@pytest.fixture
def scorer() -> AnalyticScorer:
    return AnalyticScorer()
