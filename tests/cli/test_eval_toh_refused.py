"""eval toh keeps a plan that says it cannot leave the part free apart from a wrong grasp."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from cli.evaluation.toh import REFUSED, Evaluator, Outcome, causes, diagnostics, failure_cause, markdown


def _grasp(x: float, compliant: bool) -> SimpleNamespace:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # top-down
    T[:3, 3] = [x, 0.0, 0.02]
    return SimpleNamespace(T_world_grasp=T[None], width_m=np.array([0.03]), task_compliant=compliant,
                           counts=SimpleNamespace(n_ranked=1))


def test_a_plan_that_is_not_task_compliant_is_refused_not_a_wrong_grasp():
    # a rod along x: the person holds x < 0
    x = np.linspace(-0.1, 0.1, 2001)
    rt = SimpleNamespace(gt_points=np.stack([x, np.zeros_like(x), np.full_like(x, 0.015)], axis=1), gt_human=x < 0)
    ev = Evaluator({}, [])
    on_part, off_part = ev._score(rt, _grasp(-0.05, False), {}), ev._score(rt, _grasp(0.05, False), {})
    assert not on_part.success and on_part.failure == REFUSED and not on_part.info["compromise_would_pass"]
    # refused even where the ground truth would have let it pass: the robot does not hand it over
    assert not off_part.success and off_part.failure == REFUSED and off_part.info["compromise_would_pass"]
    wrong = ev._score(rt, _grasp(-0.05, True), {})
    assert not wrong.success and wrong.failure == "holds the person's part"
    assert ev._score(rt, _grasp(0.05, True), {}).success
    assert failure_cause(on_part, Outcome(True)) == "refused honestly"

    results = [{"results": {"ours_offline": o.to_json() | {"cause": failure_cause(o, Outcome(True))},
                            "ours_gt": o.to_json()}} for o in (on_part, wrong, off_part)]
    report = {"pairs": [{"object": "rod", "task": "t", "group": "g", "human_part": "p", "n_trials": 3, "rates": {},
                         "trials": results}], "rows": []}
    d = diagnostics(report)["ours_offline"]
    assert (d["refused"], d["wrong_grasp"]) == (round(2 / 3, 4), round(1 / 3, 4))
    assert causes(report) == {"refused honestly": 2, "grasp sampling": 1}
    assert "refused honestly 2" in markdown(report)
