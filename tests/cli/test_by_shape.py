"""Objects the reasoner does not know get a plan by shape (issue 15 item 1), judged on real scans.

Three classes are left out of the reasoner and the exemplar library at once; a rendered scene of a
real scan of each, asked for under the class's own name, must come back as a ``by_shape`` plan
whose grasp holds the object and none of the part the person holds (the scan's part labels).
"""

from __future__ import annotations

import pytest

from cli.evaluation.toh import TohSettings, closing_region_counts, in_process_stack, is_success, render_trial, trials
from shared.pipeline import Pipeline

LEFT_OUT = {"hammer": "hammer a nail", "knife": "cut the bread", "mug": "drink"}
#: (class) -> (by-shape choice, object samples, person's-part samples in the closing region), filled
#: once by the first test: one stack and three plans serve the three per-class tests.
_OUTCOMES: dict[str, tuple[dict, int, int]] = {}


async def _outcomes(shared_data) -> dict[str, tuple[dict, int, int]]:
    if _OUTCOMES:
        return _OUTCOMES
    settings = TohSettings(shapes_per_pair=0, views=1, real=True, pairs=tuple(f"{c}/{t}" for c, t in LEFT_OUT.items()))
    scenes = {}
    for trial in trials(settings, shared_data):
        scenes.setdefault(trial.pair.object_class, trial)  # the first real scan of each class
    assert set(scenes) == set(LEFT_OUT)
    async with in_process_stack(False, tuple(LEFT_OUT), ablations=False) as (buses, _):
        for cls, trial in scenes.items():
            rt = render_trial(trial)
            result = await Pipeline(buses["offline"]).plan(rt.frame, cls, LEFT_OUT[cls])
            choice = result.summary()["exemplar_choice"]
            assert choice["how"] == "by_shape", choice
            assert choice["exemplar_class"] not in LEFT_OUT and 0 < choice["similarity"] <= 1
            assert result.task.object_class is None  # the reasoner really did not know it
            _OUTCOMES[cls] = (choice, *closing_region_counts(result.T_world_grasp, float(result.grasp.width_m[0]),
                                                             rt.gt_points, rt.gt_human))
    return _OUTCOMES


@pytest.mark.data
@pytest.mark.slow
@pytest.mark.timeout(1800)  # a stack with eleven exemplars' descriptors, three plans; minutes on a loaded 2-core VM
@pytest.mark.parametrize("cls", ["hammer", "knife", "mug"])
async def test_a_left_out_class_gets_a_by_shape_plan_that_keeps_the_held_part_free(shared_data, cls):
    choice, n_object, n_human = (await _outcomes(shared_data))[cls]
    assert is_success(n_object, n_human), (cls, choice, n_object, n_human)
