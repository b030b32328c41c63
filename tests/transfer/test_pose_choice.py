"""Of the poses found without part centres, the one whose size fits the objects is kept."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.transfer import pose_choice
from services.transfer.alignment import AlignmentResult, Similarity, align
from tests.transfer.test_alignment import hammer, rotation_error_deg


def _view(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hammer-like exemplar (V, 3) and a partial view of it turned by ``R``, moved by ``t``:
    ``(exemplar, query, R, t)``."""
    rng = np.random.default_rng(seed)
    X, N, _ = hammer(rng)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3)
    visible = N @ np.array([0.3, -0.2, 1.0]) > 0  # the faces toward a camera above
    return X, X[visible] @ R.T + t, R, t


def _result(query: np.ndarray, exemplar: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float,
            method: str) -> AlignmentResult:
    T = Similarity(R, t, scale)
    return AlignmentResult(T, method, 0.0, float(cKDTree(exemplar).query(T.apply(query))[0].mean()), [])


def test_a_pose_that_shrinks_the_query_is_not_chosen_for_its_small_chamfer() -> None:
    X, query, R, t = _view(2)
    right = _result(query, X, R.T, -R.T @ t + np.array([0.0, 0.03, 0.0]), 1.0, "principal_axis")  # 3 cm off
    # the query shrunk twentyfold onto the handle's top face: every point near the surface, the scale wrong
    top = np.array([0.0, 0.0, 0.01])
    shrunk = _result(query, X, R.T, top - 0.05 * R.T @ query.mean(axis=0), 0.05, "upright")
    assert shrunk.chamfer < right.chamfer
    assert pose_choice.size_ratio(query, X) == pytest.approx(1.0, rel=0.2)
    assert pose_choice.choose(query, X, None, [shrunk, right]) is right
    assert pose_choice.choose(query, X, None, [shrunk]) is shrunk  # nothing better on offer


def test_align_with_the_size_check_recovers_a_lying_tool_seen_from_above() -> None:
    X, query, R, _ = _view(0)
    result = align(query, X, up=R @ np.array([0.0, 0.0, 1.0]),
                   choose=lambda candidates: pose_choice.choose(query, X, None, candidates))
    assert result.transform.scale == pytest.approx(1.0, rel=0.15)
    assert rotation_error_deg(result.transform.rotation, R.T) < 10.0


def test_vertex_areas_share_each_triangle_among_its_corners() -> None:
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(pose_choice.vertex_areas(vertices, faces), [1 / 6, 1 / 3, 1 / 3, 1 / 6])
