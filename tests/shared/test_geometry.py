"""The rotation helpers on known answers."""

from __future__ import annotations

import numpy as np
import pytest

from shared.geometry import axis_angle, rotation_between, skew

X, Y, Z = np.eye(3)


def test_skew_is_the_cross_product():
    v, w = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.4, -1.0])
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w))


def test_axis_angle_turns_about_any_length_axis():
    np.testing.assert_allclose(axis_angle(Z, np.pi / 2) @ X, Y, atol=1e-12)
    np.testing.assert_allclose(axis_angle(5 * Z, np.pi / 2), axis_angle(Z, np.pi / 2))
    np.testing.assert_allclose(axis_angle([1.0, 1.0, 1.0], 2 * np.pi / 3) @ X, Y, atol=1e-12)


@pytest.mark.parametrize(("a", "b"), [(X, Z), (Z, Z), (Z, -Z), (X, -X), (X, -Y), ([1.0, 2.0, 3.0], [-2.0, 0.5, 1.0])])
def test_rotation_between_takes_a_onto_b(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    R = rotation_between(a, b)
    np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-9)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)


def test_rotation_between_is_the_smallest_turn():
    R = rotation_between(X, Y)
    np.testing.assert_allclose(R, axis_angle(Z, np.pi / 2), atol=1e-12)  # about the common normal


_S = np.sqrt(0.5)


@pytest.mark.parametrize(("R", "q"), [
    (np.eye(3), [0, 0, 0, 1]),
    (axis_angle(Z, np.pi / 2), [0, 0, _S, _S]),          # 90 deg about z
    (axis_angle(X, np.pi), [1, 0, 0, 0]),                # half turns: the pivot is not w
    (axis_angle(Y, np.pi), [0, 1, 0, 0]),
    (axis_angle(Z, -np.pi / 2), [0, 0, -_S, _S]),
    (np.diag([1.0, -1.0, -1.0]), [1, 0, 0, 0]),
    # the ROS optical frame in a REP 103 body frame: z forward = x, x right = -y, y down = -z
    (np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [-0.5, 0.5, -0.5, 0.5]),
])
def test_quaternions_of_known_rotations(R, q):
    from shared.geometry import matrix_to_quaternion, quaternion_to_matrix

    np.testing.assert_allclose(matrix_to_quaternion(R), q, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_quaternion_round_trip_on_random_rotations_with_w_not_negative():
    from shared.geometry import matrix_from_pose, matrix_to_quaternion, pose_from_matrix

    rng = np.random.default_rng(3)
    for _ in range(200):
        R = axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        q = matrix_to_quaternion(R)
        assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
        p, q = pose_from_matrix(T)
        np.testing.assert_allclose(matrix_from_pose(p, q), T, atol=1e-12)
