"""Bad input to the pure planners is a PlannerInputError with its code."""

from __future__ import annotations

import numpy as np
import pytest

from services.grasp_planner.checks import PlannerInputError, check_pose, check_width
from services.grasp_planner.planning import GraspQuery, plan_grasps
from shared.wire.planner import PlannerErrorCode


def code_of(fn, *args, **kw) -> str:
    with pytest.raises(PlannerInputError) as err:
        fn(*args, **kw)
    return err.value.code


def cloud(n: int):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.4, 0.5, (n, 3)).astype(np.float32)
    nrm = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (n, 1))
    return pts, nrm, np.zeros(n, np.float32), np.zeros(n, bool), np.array([0.0, -0.5, 0.5])


def test_plan_grasps_input_errors(scorer):
    def plan(*args, **kw):
        return plan_grasps(GraspQuery(*args, **kw), scorer=scorer)

    assert code_of(plan, *cloud(0)) == PlannerErrorCode.CLOUD_TOO_SMALL
    pts, nrm, heat, area, cam = cloud(50)
    assert code_of(plan, pts, nrm[:-1], heat, area, cam) == PlannerErrorCode.LENGTH_MISMATCH
    assert code_of(plan, pts, nrm, heat[:3], area, cam) == PlannerErrorCode.LENGTH_MISMATCH
    assert code_of(plan, pts, np.zeros_like(nrm), heat, area, cam) == PlannerErrorCode.ZERO_VECTOR
    assert code_of(plan, pts, nrm, heat, area, cam,
                   platform="legged") == PlannerErrorCode.MISSING_FIELD
    sheared = np.eye(4)
    sheared[0, 1] = 0.3
    assert code_of(plan, pts, nrm, heat, area, cam, platform="legged",
                   T_world_ee=sheared) == PlannerErrorCode.INVALID_POSE
    assert code_of(plan, pts, nrm, heat, area, cam,
                   table=(np.zeros(3), 0.0)) == PlannerErrorCode.ZERO_VECTOR


def test_pose_and_width_checks():
    R = np.eye(4)
    assert check_pose(R, "T") is not None
    scaled = np.diag([2.0, 1.0, 1.0, 1.0])
    mirrored = np.diag([-1.0, 1.0, 1.0, 1.0])
    bad_row = np.eye(4)
    bad_row[3, 0] = 1.0
    for T in (scaled, mirrored, bad_row):
        assert code_of(check_pose, T, "T") == PlannerErrorCode.INVALID_POSE
    assert check_width(0.05, 0.08) == 0.05
    for w in (-0.01, 0.081):
        assert code_of(check_width, w, 0.08) == PlannerErrorCode.WIDTH_OUT_OF_RANGE
