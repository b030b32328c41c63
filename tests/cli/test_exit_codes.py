"""``plan`` and ``handover`` exit codes end to end (README, "Exit codes"), their ``main()`` on one real
stack of five processes (the session's shared one): 0 for a task-compliant grasp, 2 when a stage
fails, 3 with the one-line compromise when no grasp leaves the person's part free; ``handover``
refuses that plan before the arm moves unless ``--allow-compromise``.

The scene with no free grasp is a procedural flashlight standing on its 3 cm head: a level hand's
palm needs its centre 3.5 cm above the table, so every grasp closes on the body the person holds
to light the way (the planner's known-answer test, ``test_task_compliance``, on a rendered frame)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli.handover import EXIT_NOT_TASK_COMPLIANT as HANDOVER_NOT_COMPLIANT
from cli.main import main
from cli.plan import EXIT_NOT_TASK_COMPLIANT, EXIT_PIPELINE_FAILED
from database.scenes import bundled_scene
from tests.helpers import DetachedStack

pytestmark = pytest.mark.slow  # the shared stack of five processes (about a minute to start) and a rendered scene
FLASHLIGHT_TASK = ("flashlight", "look under the bed")


def standing_flashlight_scene(path: Path) -> Path:
    """A procedural flashlight (shape seed 2: head 2.9 cm long, 2.1 cm radius) standing on its head
    in the middle of the table, seen from the robot's side; written as a scene file."""
    from database.render import PlacedObject, look_at, part_colours, render
    from database.shapes import generate
    from shared.scene import save_scene

    mesh = generate("flashlight", 2)
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # +x, the head end, down
    v = mesh.vertices @ R.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.55 - v[:, 0].mean(), -v[:, 1].mean(), -v[:, 2].min()]
    placed = PlacedObject("flashlight", mesh, T, part_colours(np.random.default_rng(0), len(mesh.part_names)))
    scene = render([placed], look_at(np.array([0.15, -0.2, 0.55]), np.array([0.55, 0.0, 0.06])), seed=0)
    return save_scene(path, scene)


def no_object_scene(path: Path) -> Path:
    """The bundled hammer scene with its depth replaced by the bare table's: perception finds nothing."""
    with np.load(bundled_scene("hammer_table")[0]) as z:
        arrays = {k: z[k] for k in z.files if k not in ("mask", "instance_ids", "part_ids", "meta_json")}
    K, T = arrays["K"], arrays["T_world_camera"]
    v, u = np.mgrid[0:arrays["depth"].shape[0], 0:arrays["depth"].shape[1]]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1) @ T[:3, :3].T
    depth = -T[2, 3] / rays[..., 2]  # where each pixel's ray meets z = 0 (the camera looks down)
    arrays["depth"] = np.where(depth > 0, depth, 0).astype(np.float32)
    np.savez_compressed(path, **arrays)
    return path


@pytest.fixture(scope="module")
def stack(shared_stack: DetachedStack) -> DetachedStack:
    return shared_stack


@pytest.fixture(scope="module")
def flashlight(tmp_path_factory) -> Path:
    return standing_flashlight_scene(tmp_path_factory.mktemp("scenes") / "standing_flashlight.npz")


def run(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_plan_exits_0_on_a_compliant_grasp_and_2_when_a_stage_fails(stack, tmp_path, capsys):
    scene, target, task = bundled_scene("hammer_table")
    rc, out, err = run(capsys, "plan", "--endpoint", stack.endpoint, "--scene", str(scene), "--object", target,
                       "--task", task, "--json", "--quiet")
    assert rc == 0, err
    assert json.loads(out)["grasp"]["task_compliant"] is True and "not task compliant" not in err
    bare = no_object_scene(tmp_path / "bare.npz")
    rc, out, err = run(capsys, "plan", "--endpoint", stack.endpoint, "--scene", str(bare), "--object", target,
                       "--task", task, "--quiet")
    assert rc == EXIT_PIPELINE_FAILED == 2 and not out
    (line,) = err.strip().splitlines()
    assert line.startswith("plan failed at perception: NO_"), line


def test_plan_exits_3_with_the_one_line_compromise_when_no_grasp_leaves_the_part_free(stack, flashlight, tmp_path,
                                                                                     capsys):
    rc, _, err = run(capsys, "plan", "--endpoint", stack.endpoint, "--scene", str(flashlight), "--object",
                     FLASHLIGHT_TASK[0], "--task", FLASHLIGHT_TASK[1], "--out", str(tmp_path), "--quiet")
    assert rc == EXIT_NOT_TASK_COMPLIANT == 3, err
    (line,) = err.strip().splitlines()
    assert line.startswith("plan: not task compliant: no reachable grasp leaves the body free; the best compromise "
                           "holds "), line
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["grasp"]["task_compliant"] is False and result["grasp"]["human_overlap"] > 0
    assert f"holds {result['grasp']['human_overlap']} of its points" in line


def test_handover_refuses_the_compromise_before_the_arm_moves_unless_allowed(stack, flashlight, capsys):
    args = ["handover", "--endpoint", stack.endpoint, "--scene", str(flashlight), "--object", FLASHLIGHT_TASK[0],
            "--task", FLASHLIGHT_TASK[1], "--json", "--timeout", "240"]
    rc, out, err = run(capsys, *args)
    assert rc == HANDOVER_NOT_COMPLIANT == 3, err
    refused = json.loads(out)
    assert refused["state"] == "aborted" and "NOT_TASK_COMPLIANT" in refused["reason"]
    assert "the robot would hold the body" in refused["reason"]
    assert not any(e["kind"] == "motion" for e in refused["events"])  # the arm never moved
    # allowed, the bridge goes on to plan the motion; which part it then says the robot holds is the
    # tree's test (tests/robot_bridge/test_compromise.py): here the compromise holds the body, and
    # presenting the body to the person with the hand on it is out of the arm's reach
    rc, out, err = run(capsys, *args, "--allow-compromise")
    allowed = json.loads(out)
    assert "NOT_TASK_COMPLIANT" not in (allowed["reason"] or ""), allowed["reason"]
    if allowed["state"] == "succeeded":
        assert rc == 0 and any("the robot holds the body" in e["message"] for e in allowed["events"])
    else:
        assert rc == 1 and "handover" in allowed["reason"], allowed["reason"]
