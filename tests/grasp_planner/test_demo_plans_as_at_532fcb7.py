"""The planner answers the demo's plan requests as it did at 532fcb7, before it was made faster.

``data/demo_plans.{npz,json}``: the ``plan_grasp`` query of each of the demo's six object-task pairs
(``cli.demo.DEMO_PAIRS`` on ``database/scenes``, captured through the in-process pipeline at 532fcb7:
the object cloud, its normals, human heat and area as the request carried them, float32) and what
the planner of 532fcb7 answered with the service's defaults: every sampled candidate's centre and
width in sampling order, the ranked grasps' poses, widths, J, quality, joints and the counts. A
speed-up must leave all of it as it was (floating point within 1e-9, order and counts exact).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.grasp_planner.antipodal import sample_grasps
from services.grasp_planner.checks import check_cloud, check_direction
from services.grasp_planner.frames import ObservedScene
from services.grasp_planner.planning import GraspQuery, plan_grasps

DATA = Path(__file__).parent / "data"
CASES = json.loads((DATA / "demo_plans.json").read_text())


@pytest.fixture(scope="module")
def stored():
    with np.load(DATA / "demo_plans.npz") as z:
        return {k: z[k] for k in z.files}


def query_of(name: str, stored: dict[str, np.ndarray]) -> GraspQuery:
    case = CASES[name]
    normal, offset = case["table"]
    return GraspQuery(stored[f"{case['scene']}/points"], stored[f"{case['scene']}/normals"],
                      stored[f"{name}/human_heat"], stored[f"{name}/human_area"], np.asarray(case["camera_position"]),
                      table=(np.asarray(normal), offset))


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_demo_plan_is_that_of_532fcb7(name: str, stored, scorer, kin) -> None:
    case, query = CASES[name], query_of(name, stored)
    plan = plan_grasps(query, scorer=scorer, kin=kin)
    assert (plan.n_sampled, plan.n_rejected, plan.n_ranked) == (case["n_sampled"], case["n_rejected"], case["n_ranked"])
    assert (plan.n_ik_checked, plan.n_unreachable) == (case["n_ik_checked"], case["n_unreachable"])
    assert plan.full_antipodal.tolist() == case["full_antipodal"]
    assert plan.human_overlap.tolist() == case["human_overlap"]
    for key in ("T_world_grasp", "width_m", "J", "q", "s_heat", "q_grasp", "q_pregrasp"):
        np.testing.assert_allclose(getattr(plan, key), stored[f"{name}/plan/{key}"], rtol=0, atol=1e-9, err_msg=key)


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_demo_candidates_are_those_of_532fcb7(name: str, stored) -> None:
    """Every candidate the sampler keeps, in its order (the ranking breaks ties by it), on the scene
    :func:`plan_grasps` builds."""
    query = query_of(name, stored)
    scene = ObservedScene(query.points.astype(float), check_cloud(query.points, query.normals), query.camera_position,
                          np.zeros((0, 3)), check_direction(query.table[0], "table.normal"), query.table[1])
    cand = sample_grasps(scene).candidates
    np.testing.assert_allclose(np.column_stack([cand.T_world_grasp[:, :3, 3], cand.width_m]),
                               stored[f"{name}/candidates/centre_width"], rtol=0, atol=1e-9)
