"""The end of an alignment found without part centres is chosen by the shape along the main axis."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.transfer import flip
from services.transfer.alignment import AlignmentResult, Similarity
from shared.geometry import axis_angle
from tests.transfer.test_alignment import box_surface, hammer, rotation_error_deg


def _scene(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hammer-like exemplar (V, 3), the labels (0 handle, 1 head) of the view's points, and a
    partial view of it turned by ``R`` and moved by ``t``: ``(exemplar, labels, query, R, t)``;
    ``x = R.T @ (q - t)`` takes the view back."""
    rng = np.random.default_rng(seed)
    X, N, labels = hammer(rng)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3)
    visible = N @ np.array([0.3, -0.2, 1.0]) > 0  # the faces toward a camera above
    return X, labels[visible], X[visible] @ R.T + t, R, t


def _result(query: np.ndarray, exemplar: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float = 1.0,
            method: str = "principal_axis") -> AlignmentResult:
    T = Similarity(R, t, scale)
    chamfer = float(cKDTree(exemplar).query(T.apply(query))[0].mean())
    return AlignmentResult(T, method, 0.0, chamfer, [])


def _wrong_end(query: np.ndarray, X: np.ndarray, R: np.ndarray, t: np.ndarray) -> AlignmentResult:
    """The true alignment followed by a half turn of the exemplar frame about the axis across the
    handle (z) through the middle of the object: the head lands on the handle's end."""
    H, c = axis_angle(np.array([0.0, 0.0, 1.0]), np.pi), X.mean(axis=0)
    return _result(query, X, H @ R.T, -H @ R.T @ t - H @ c + c)


@pytest.mark.parametrize("seed", range(3))
def test_a_flipped_asymmetric_object_is_flipped_back(seed: int) -> None:
    X, labels, query, R, t = _scene(seed)
    wrong = _wrong_end(query, X, R, t)
    tree = cKDTree(X)
    on_head = tree.query(wrong.transform.apply(query))[1] >= 1500  # its 1500 handle vertices come first
    assert (~on_head[labels == 1]).mean() > 0.5  # the wrong end: the view's head lies on the handle
    result, choice = flip.oriented(query, X, None, wrong)
    assert choice.swapped and choice.preference < -flip.MIN_MARGIN
    assert result.method == "principal_axis+flip" and result.axis_pairs == []
    assert rotation_error_deg(result.transform.rotation, R.T) < 10.0
    back = result.transform.apply(query)
    truth = (query - t) @ R  # each query point where it belongs on the exemplar
    assert np.linalg.norm(back - truth, axis=1).mean() < 0.02  # 8 % of the length
    on_head = tree.query(back)[1] >= 1500
    assert (on_head == (labels == 1)).mean() > 0.9


def test_the_right_end_is_kept() -> None:
    X, _, query, R, t = _scene(0)
    right = _result(query, X, R.T, -R.T @ t)
    result, choice = flip.oriented(query, X, None, right)
    assert result is right and not choice.swapped and choice.preference > flip.MIN_MARGIN


def test_an_object_alike_from_both_ends_is_left_alone() -> None:
    rng = np.random.default_rng(1)
    X, _ = box_surface([0, 0, 0], [0.03, 0.25, 0.02], 2000, rng)
    H = axis_angle(np.array([0.0, 0.0, 1.0]), np.pi)
    base = _result(X, X, H, np.zeros(3))
    result, choice = flip.oriented(X, X, None, base)
    assert result is base and not choice.swapped and "both ends" in choice.reason


def test_profiles_read_the_ends_of_an_asymmetric_object() -> None:
    X, _, _, _, _ = _scene(0)
    profile = flip.axial_profile(X, np.array([0.0, 1.0, 0.0]))
    assert profile.mass.sum() == pytest.approx(1.0)
    assert profile.mass[-2:].sum() > 2 * profile.mass[:2].sum()  # the head is at +y
    assert profile.width[-1] > 2 * profile.width[0]
    assert flip.end_preference(profile, profile) == pytest.approx(1.0)
    assert flip.end_preference(profile, profile.reversed()) == pytest.approx(-1.0)


def test_a_pose_that_shrinks_the_query_is_not_chosen_for_its_small_chamfer() -> None:
    X, _, query, R, t = _scene(2)
    right = _result(query, X, R.T, -R.T @ t + np.array([0.0, 0.03, 0.0]))  # 3 cm off along the handle
    # the query shrunk twentyfold onto the handle's top face: every point near the surface, the scale wrong
    top = np.array([0.0, 0.0, 0.01])
    shrunk = _result(query, X, R.T, top - 0.05 * R.T @ query.mean(axis=0), scale=0.05, method="upright")
    assert shrunk.chamfer < right.chamfer
    assert flip.size_ratio(query, X) == pytest.approx(1.0, rel=0.2)
    chosen, _ = flip.choose(query, X, None, [shrunk, right])
    assert chosen is right


def test_vertex_areas_share_each_triangle_among_its_corners() -> None:
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(flip.vertex_areas(vertices, faces), [1 / 6, 1 / 3, 1 / 3, 1 / 6])
