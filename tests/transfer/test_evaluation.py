"""The evaluation's building blocks: partial views, part mappings, metrics, the canonical condition."""

from __future__ import annotations

import numpy as np
import pytest

from services.transfer.evaluation import (
    _canonical,
    centre_scale_only,
    human_part,
    metrics,
    part_mapping,
    random_pose,
    render_partial,
    scores,
)
from services.transfer.training import LabelledShape
from tests.transfer.shapes import icosphere


def test_part_mapping_matches_names_handles_and_the_rest() -> None:
    assert part_mapping(["handle", "head"], ["handle", "head"]) == [("handle", "handle"), ("head", "head")]
    assert part_mapping(["handles", "blades"], ["pan", "handle"]) == [("handles", "handle"), ("blades", "pan")]
    assert part_mapping(["handle", "blade"], ["body", "handle"]) == [("handle", "handle"), ("blade", "body")]
    assert part_mapping(["a", "b", "c"], ["x", "y"]) == []
    assert human_part(["body", "handle"]) == "handle" and human_part(["body", "head"]) == "body"


def test_scores_and_pooled_metrics() -> None:
    truth = np.array([1, 1, 0, 0], bool)
    pred = np.array([1, 0, 1, 0], bool)
    s = scores(pred, truth)
    assert s == {"accuracy": 50.0, "tp": 1, "fp": 1, "fn": 1}
    none_seen = scores(np.zeros(4, bool), np.zeros(4, bool))
    m = metrics([s, none_seen])
    assert m == {"accuracy": 75.0, "precision": 50.0, "recall": 50.0}


def test_render_partial_sees_one_side_of_a_sphere() -> None:
    V, F = icosphere(3, radius=0.1)
    shape = LabelledShape("ball", "ball", V, F, (V[:, 2] > 0).astype(np.int64), ["low", "high"])
    points, nearest, eye = render_partial(shape, np.random.default_rng(0), n_points=500)
    assert 50 <= len(points) <= 500 and nearest.shape == (len(points),)
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 0.1, atol=3e-3)
    assert (points @ eye > 0).all()  # only the hemisphere facing the camera
    assert np.linalg.norm(points - V[nearest], axis=1).max() < 0.02


def test_canonical_condition_undoes_the_random_pose() -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(200, 3)) * [0.1, 0.02, 0.01]
    pose = random_pose(rng)
    world = pose.apply(pts)
    res = _canonical(pts, 2 * pts, pose)
    np.testing.assert_allclose(res.transform.apply(world), 2 * pts, atol=1e-9)
    base = centre_scale_only(world, pts)
    np.testing.assert_allclose(base.rotation, np.eye(3))
    assert base.scale == pytest.approx(1.0)


def test_quick_evaluation_with_the_committed_weights(tmp_path) -> None:
    from database.weights import available_models
    from services.transfer.evaluation import QUICK, evaluate, markdown

    models = available_models()
    assert "xyz" in models
    report, records = evaluate(QUICK, {"xyz": models["xyz"]}, None, cache_root=tmp_path)
    s = report["summary"]["procedural"]
    rows = {(r["method"], r["condition"]): r for r in s["table1"]}
    assert set(rows) == {(m, c) for m in ("network (xyz)", "untrained network (xyz)", "xyz NN (no network)")
                         for c in ("aligned", "no_centres", "rotated", "canonical")}
    assert all(0 <= r["accuracy"] <= 100 for r in s["table1"])
    assert rows[("network (xyz)", "aligned")]["accuracy"] > 60
    assert [(r["source"], r["target"]) for r in s["table3"]][:1] == [("hammer", "screwdriver")]
    assert "### Table 3" in markdown(report["summary"], report["meta"])
    assert {r["kind"] for r in records} == {"matched", "cross"}
