"""The vectorised roll search finds the rotations the one-candidate-at-a-time search found.

``data/alignment_before_vectorised.json`` holds, for each cloud of ``test_alignment.py``, the rotation
and scale the search gave before it scored all roll candidates together (commit 2b64ea1); the search
today must land within 1 degree of each. The search runs as the transfer runs it: its coarse turns
on the exemplar's :class:`NearestGrid`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.transfer.alignment import align, align_upright, part_centres
from services.transfer.nearest import NearestGrid
from tests.transfer.test_alignment import hammer, mug, rotation_error_deg, upright_view

BEFORE = json.loads((Path(__file__).parent / "data" / "alignment_before_vectorised.json").read_text())
UP = np.array([0.0, 0.0, 1.0])


def search(name: str):
    """The alignment result of the named test cloud."""
    kind, _, arg = name.partition(":")
    if kind == "hammer_part_axis":
        seed = int(arg)
        rng = np.random.default_rng(seed)
        X, N, labels = hammer(rng)
        R_true = Rotation.random(random_state=seed).as_matrix()
        t_true = rng.normal(size=3)
        visible = (N @ rng.normal(size=3)) > 0
        query = 2.5 * X[visible] @ R_true.T + t_true
        names = ["handle", "head"]
        return align(query, X, pairs=[("handle", "handle"), ("head", "head")],
                     query_centres=part_centres(query, labels[visible], names),
                     exemplar_centres=part_centres(X, labels, names), grid=NearestGrid.build(X))
    if kind == "hammer_principal":
        X, _, _ = hammer(np.random.default_rng(7))
        return align(X @ Rotation.random(random_state=3).as_matrix().T, X, grid=NearestGrid.build(X))
    if kind in ("mug_align", "mug_upright"):
        yaw, camera = arg.split("/")
        X, N, _ = mug(np.random.default_rng(int(float(yaw))))
        query, _ = upright_view(X, N, float(yaw), json.loads(camera))
        if kind == "mug_align":
            return align(query, X, up=UP, grid=NearestGrid.build(X))
        return align_upright(query, X, cKDTree(X), UP, grid=NearestGrid.build(X))
    if kind == "other_mug_upright":
        X, _, _ = mug(np.random.default_rng(0))
        Y, N, _ = mug(np.random.default_rng(1), radius_m=0.045, height_m=0.075, handle_x_m=0.06,
                      handle_size_m=(0.03, 0.012, 0.05))
        query, _ = upright_view(Y, N, 160.0, [0.2, 1.0, 0.5])
        return align_upright(query, X, cKDTree(X), UP, grid=NearestGrid.build(X))
    raise KeyError(name)


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_the_vectorised_search_finds_the_rotation_found_before(name: str) -> None:
    before = BEFORE[name]
    result = search(name)
    assert result.method == before["method"]
    assert rotation_error_deg(result.transform.rotation, np.asarray(before["rotation"])) < 1.0
    assert result.transform.scale == pytest.approx(before["scale"], rel=0.01)


DEMO = json.loads((Path(__file__).parent / "data" / "demo_transfers.json").read_text())


@pytest.fixture(scope="module")
def demo_transferer(tmp_path_factory):
    """A network-less transferer with the bundled exemplars the six demo transfers use."""
    from database.exemplars import get_exemplar
    from services.transfer.pipeline import Transferer

    t = Transferer(None, cache_dir=tmp_path_factory.mktemp("operators"))
    for entry_id in sorted({case["exemplar"] for case in DEMO.values()}):
        ex = get_exemplar(entry_id)
        t.add_exemplar(ex.id, ex.object_class, list(ex.part_names), ex.vertices, ex.faces, ex.part_labels,
                       ex.human_heat, ex.human_area)
    return t


@pytest.mark.parametrize("name", sorted(DEMO))
def test_the_demo_transfers_align_as_at_c15b57b(name: str, demo_transferer) -> None:
    """``data/demo_transfers.{npz,json}``: the transfer query of each bundled demo plan (scene: task,
    captured from ``aft-handover plan`` on ``database/scenes`` at c15b57b, points as float32) and the
    rotation and scale the search of c15b57b gave it. On these clouds the best roll turns lead the
    next by under 1 % of chamfer, so this catches any change to the numbers the search decides on."""
    case = DEMO[name]
    with np.load(Path(__file__).parent / "data" / "demo_transfers.npz") as z:
        points = z[name].astype(np.float64)
    result = demo_transferer.align(points, demo_transferer.exemplars[case["exemplar"]],
                                   [tuple(p) for p in case["pairs"]],
                                   {k: np.asarray(v) for k, v in case["query_centres"].items()},
                                   None if case["up"] is None else np.asarray(case["up"]))
    assert result.method == case["method"]
    assert rotation_error_deg(result.transform.rotation, np.asarray(case["rotation"])) < 1.0
    assert result.transform.scale == pytest.approx(case["scale"], rel=0.01)
