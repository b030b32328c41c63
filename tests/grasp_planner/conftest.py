from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.kinematics import PandaKinematics
from services.grasp_planner.scorers import AnalyticScorer

TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)


@pytest.fixture(scope="session")
def kin() -> PandaKinematics:
    return PandaKinematics()


@pytest.fixture
def scorer() -> AnalyticScorer:
    return AnalyticScorer()
