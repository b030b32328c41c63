"""``eval toh``: the success test's geometry on known answers, the summary's arithmetic, the trials
(procedural and real), and the command end to end in its quick setting."""

from __future__ import annotations

import functools
import json
import os
import subprocess
from collections.abc import Callable, Iterator
from subprocess import CompletedProcess

import numpy as np
import pytest

from cli.evaluation.toh import (
    GROUPS,
    METHODS,
    MIN_HELD_POINTS,
    PAIRS,
    QUICK,
    Outcome,
    TohSettings,
    Trial,
    area_scores,
    closing_region_counts,
    failure_cause,
    is_success,
    leave_out_classes,
    reasoner_without,
    render_trial,
    summarise,
    surface_samples,
    trials,
)
from services.grasp_planner.gripper import FRANKA_HAND
from shared.settings import free_port
from tests.cli.test_stack import CLI
from tests.helpers import REPO


def _pose(R: np.ndarray, t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_closing_region_is_the_volume_between_the_finger_pads():
    # the box (min, max corners) between the pads at a 4 cm opening: a micrometre in, it holds; out, it does not
    lo = np.array([-0.011, -0.02, FRANKA_HAND.tip_z_m - FRANKA_HAND.finger_length_m])
    hi = np.array([0.011, 0.02, FRANKA_HAND.tip_z_m])
    step = 1e-6 * np.eye(3)  # one axis at a time
    corners = np.array([lo + 1e-6, hi - 1e-6, *(lo - step), *(hi + step)])
    assert closing_region_counts(np.eye(4), 0.04, corners, np.zeros(8, bool)) == (2, 0)
    # in the grasp frame: centre, beyond the opening, beside the fingers, behind the finger base, past the tips
    local = np.array([[0, 0, 0], [0, 0.019, -0.04], [0, 0.021, 0], [0.012, 0, 0], [0, 0, -0.046], [0, 0, 0.01]])
    human = np.array([False, True, True, True, True, True])
    assert closing_region_counts(np.eye(4), 0.04, local, human) == (2, 1)


def test_closing_region_follows_the_grasp_pose():
    # approach along world -z (top-down), closing along world x, centred at (0.5, 0, 0.1)
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: x, y (closing), z (approach)
    T = _pose(R, (0.5, 0.0, 0.1))
    points = np.array([[0.5 + 0.015, 0.0, 0.1], [0.5, 0.015, 0.1], [0.5, 0.0, 0.1 + 0.03], [0.5, 0.0, 0.1 - 0.02]])
    inside, _ = closing_region_counts(T, 0.04, points, np.zeros(4, bool))
    assert inside == 2  # along the closing axis, and behind the centre toward the palm; not beside, not past tips


def test_success_needs_the_object_and_none_of_the_persons_part():
    assert is_success(MIN_HELD_POINTS, 0)
    assert not is_success(MIN_HELD_POINTS - 1, 0)
    assert not is_success(500, 1)


def test_surface_samples_are_area_uniform_and_labelled_by_the_nearest_corner():
    # a 1 x 1 square whose corner (1, 1) is part 1, and a separate 1 x 0.25 sliver of part 1 at x in [2, 3]
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [3, 0.25, 0], [2, 0.25, 0]],
                 float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    labels = np.array([0, 0, 1, 0, 1, 1, 1, 1])
    points, lab = surface_samples(v, f, labels, 20_000, np.random.default_rng(0))
    assert points.shape == (20_000, 3) and np.all(points[:, 2] == 0)
    assert np.mean(points[:, 0] > 1.5) == pytest.approx(0.2, abs=0.02)  # 0.25 of 1.25 m^2
    assert np.all(lab[points[:, 0] > 1.5] == 1)
    near_corner = (points[:, 0] > 0.8) & (points[:, 0] < 1.5) & (points[:, 1] > 0.8)
    far_corner = (points[:, 0] < 0.3) & (points[:, 1] < 0.3)
    assert np.all(lab[near_corner] == 1) and np.all(lab[far_corner] == 0)


def test_area_scores():
    assert area_scores(np.array([1, 1, 0, 0], bool), np.array([1, 0, 1, 0], bool)) == {"precision": 0.5, "recall": 0.5}
    assert area_scores(np.zeros(3, bool), np.ones(3, bool)) == {"precision": 0.0, "recall": 0.0}


def _trial(key: str) -> Trial:
    pair = next(p for p in PAIRS if p.key == key)
    return Trial(pair, "procedural", "x", None, 0, 0)  # type: ignore[arg-type]


def test_summary_rates_per_pair_group_and_average():
    ok, bad = Outcome(True, 100, 0), Outcome(False, 100, 3, "holds the person's part")
    every = dict.fromkeys((m for m in METHODS if m != "ours_openai"), ok)
    records = [(_trial("mug/drink"), every), (_trial("mug/drink"), {**every, "agnostic": bad}),
               (_trial("knife/cut the bread"), {**every, "agnostic": bad}),
               (_trial("scissors/cut paper"), every), (_trial("spoon/open a jar"), {**every, "agnostic": bad})]
    report = summarise(records, openai_configured=False)
    rows = {r["method"]: r for r in report["rows"]}
    agnostic = rows[METHODS["agnostic"]]
    assert agnostic["groups"] == {"conventional_simple": 0.25, "conventional_complex": 1.0, "unconventional": 0.0}
    assert agnostic["average"] == pytest.approx((0.5 + 0 + 1 + 0) / 4)
    assert rows[METHODS["ours_offline"]]["average"] == 1.0
    openai = next(r for r in report["rows"] if r["method"].startswith(METHODS["ours_openai"]))
    assert "not configured" in openai["method"] and openai["average"] is None
    mug = next(p for p in report["pairs"] if p["object"] == "mug")
    assert mug["n_trials"] == 2 and mug["rates"]["agnostic"] == 0.5 and len(mug["trials"]) == 2


def test_benchmark_covers_three_groups_and_its_trials_are_deterministic():
    assert {p.group for p in PAIRS} == set(GROUPS)
    assert all(sum(p.group == g for p in PAIRS) >= 3 for g in GROUPS)
    a = [(t.pair.key, t.shape, t.view, t.seed) for t in trials(QUICK, None)]
    assert a == [(t.pair.key, t.shape, t.view, t.seed) for t in trials(QUICK, None)]
    assert len(a) == len(QUICK.pairs) and len({s for *_, s in a}) == len(a)
    with pytest.raises(ValueError, match="unknown pairs"):
        TohSettings(pairs=("mug/juggle",)).selected()


def test_leave_out_selects_the_classes_pairs_and_removes_the_class_from_the_reasoner():
    from database.knowledge import load_knowledge
    from services.llm_reasoner.providers.offline import reason_task
    from services.llm_reasoner.settings import ReasonerSettings

    every = leave_out_classes(["all"])
    assert set(every) == {p.object_class for p in PAIRS} and len(every) == len(set(every))
    assert [p.key for p in TohSettings(leave_out=("spoon",)).selected()] == ["spoon/stir the soup", "spoon/open a jar"]
    with pytest.raises(ValueError, match="unknown classes"):
        TohSettings(leave_out=("teapot",)).selected()
    settings = reasoner_without(ReasonerSettings(provider="offline", audit_log="off"), ("mug", "spoon"))
    table, _ = load_knowledge(settings.knowledge, exclude_classes=settings.exclude_classes)
    assert reason_task(table, "mug", "drink").object_class is None
    assert reason_task(table, "spoon", "stir the soup").object_class is None
    assert reason_task(table, "knife", "cut the bread").object_class == "knife"


def test_rendered_trial_ground_truth_matches_the_persons_part():
    rt = render_trial(next(trials(TohSettings(shapes_per_pair=1, views=1, real=False, pairs=("mug/drink",)), None)))
    assert 0.02 < rt.gt_human.mean() < 0.5  # the handle: a part, not the whole mug
    visible = (rt.scene.instance_ids == 1) & (rt.scene.part_ids == rt.part_id)
    assert visible.any()
    pix = np.flatnonzero(rt.scene.instance_ids.ravel() == 1)
    assert rt.cloud_human(pix).sum() == visible.sum()


def test_real_scans_join_the_pairs_of_their_class(shared_data):
    real = [t for t in trials(TohSettings(shapes_per_pair=0, views=1, pairs=("hammer/hammer a nail",)), shared_data)]
    assert {t.shape for t in real} == {"ycb_hammer", "contactdb_hammer"}
    rt = render_trial(real[0])
    assert rt.gt_human.any() and (~rt.gt_human).any()
    assert ((rt.scene.instance_ids == 1) & (rt.scene.part_ids == rt.part_id)).any()


@pytest.fixture(scope="module")
def eval_runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Callable[[], CompletedProcess[str]]]]:
    """The two ``eval toh`` runs of the tests below, started side by side at the first one's setup
    (each keeps about one core busy: together they take about the longer one's time on two cores;
    OpenMP threads wait passively so that neither spins on the core the other needs). Each test gets
    its run's outcome, waited for up to 300 s."""
    openai = {"AFT_LLM_PROVIDER": "openai", "AFT_LLM_BASE_URL": f"http://127.0.0.1:{free_port()}/v1",
              "AFT_LLM_MODEL": "none", "AFT_LLM_MAX_RETRIES": "0", "AFT_LLM_TIMEOUT_S": "3", "AFT_LLM_AUDIT_LOG": "off"}
    runs = {"quick": (["eval", "toh", "--quick", "--json", "--no-openai"], {}),
            "openai": (["eval", "toh", "--pairs", "mug/drink", "--shapes", "1", "--views", "1", "--no-real", "--json"],
                       openai)}
    out = tmp_path_factory.mktemp("eval_runs")
    procs = {}
    for name, (args, env) in runs.items():
        with open(out / f"{name}.out", "w") as stdout, open(out / f"{name}.err", "w") as stderr:  # files: no pipe fills
            procs[name] = subprocess.Popen([*CLI, *args], cwd=REPO, stdout=stdout, stderr=stderr, text=True,
                                           env={**os.environ, "OMP_WAIT_POLICY": "PASSIVE", **env})

    def outcome(name: str) -> CompletedProcess[str]:
        procs[name].wait(300)
        return CompletedProcess(procs[name].args, procs[name].returncode, (out / f"{name}.out").read_text(),
                                (out / f"{name}.err").read_text())

    try:
        yield {name: functools.partial(outcome, name) for name in procs}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(30)


def test_eval_toh_quick_json_reports_every_method_and_trial(eval_runs):
    out = eval_runs["quick"]()
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert set(report) == {"rows", "pairs"}
    leave_out_only = {METHODS["ours_xyz"], METHODS["ours_untrained"]}  # the transfer ablations run left out
    assert len(report["rows"]) == len(METHODS) - len(leave_out_only)
    assert not {r["method"] for r in report["rows"]} & leave_out_only
    for row in report["rows"]:
        assert set(row) == {"method", "groups", "average"} and set(row["groups"]) == set(GROUPS)
        if "not configured" not in row["method"]:
            assert all(0.0 <= x <= 1.0 for x in [*row["groups"].values(), row["average"]])
    assert [p["object"] + "/" + p["task"] for p in report["pairs"]] == list(QUICK.pairs)
    for pair in report["pairs"]:
        for trial in pair["trials"]:
            for result in trial["results"].values():
                assert result["success"] == is_success(result["n_object"], result["n_human"])
    assert "eval toh" in out.stderr  # the progress bar


def test_openai_row_runs_when_configured_and_records_the_providers_coded_error(eval_runs):
    out = eval_runs["openai"]()
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    row = next(r for r in report["rows"] if r["method"].startswith(METHODS["ours_openai"]))
    assert "not configured" not in row["method"] and row["average"] == 0.0  # nothing answers on that port
    result = report["pairs"][0]["trials"][0]["results"]["ours_openai"]
    assert not result["success"] and result["failure"].startswith("task_reasoning: ")


async def test_a_crashing_handler_becomes_a_coded_internal_error():
    """In process as over the bus: one crashing trial is a recorded failure, not the end of the run."""
    from shared.bus import RemoteError
    from shared.channels import rpc
    from shared.testing import InProcessBus
    from shared.wire.common import HealthRequest

    class Crashing:
        name = "grasp-planner"

        def handlers(self):
            async def plan_grasp(request, ctx):
                raise ValueError("cannot reshape array of size 0")

            return {"plan_grasp": plan_grasp}

    with pytest.raises(RemoteError) as err:
        await InProcessBus({"grasp-planner": Crashing()}, wire=False).call(rpc("grasp-planner", "plan_grasp"),
                                                                         HealthRequest())
    assert err.value.code == "INTERNAL" and "ValueError: cannot reshape" in err.value.message


def test_failure_cause_names_the_first_stage_at_fault():
    good_labels = Outcome(True, info={"area": {"precision": 0.9, "recall": 0.9}})
    bad_labels = Outcome(True, info={"area": {"precision": 0.9, "recall": 0.1}})
    touching = dict(good_in_top_k=2, missed_in_grasp=0, flagged_in_grasp=0)
    assert failure_cause(Outcome(True), good_labels) == ""
    assert failure_cause(Outcome(False, failure="task_reasoning: UNKNOWN_OBJECT_OR_TASK"), good_labels) \
        == "task_reasoning"
    assert failure_cause(Outcome(False, failure="grasp_planning: NO_GRASP"), good_labels) == "grasp sampling"
    assert failure_cause(Outcome(False, 50, 5, info={**touching, "good_in_top_k": 0}), good_labels) == "grasp sampling"
    missed = Outcome(False, 50, 5, info={**touching, "missed_in_grasp": 3})
    assert failure_cause(missed, good_labels) == "transfer"
    assert failure_cause(missed, bad_labels) == "reasoning"
    assert failure_cause(Outcome(False, 50, 5, info={**touching, "flagged_in_grasp": 4}), good_labels) \
        == "grasp selection"
    assert failure_cause(Outcome(False, 50, 5, info=touching), good_labels) == "unseen side"
