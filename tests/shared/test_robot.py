"""The kernel's robot model: Franka's ready pose, and the gripper poses around a grasp."""

from __future__ import annotations

import numpy as np
import pytest

from shared.robot import LIFT_M, PANDA_READY_Q, lift_pose, offset_along_approach


def test_the_ready_pose_is_frankas_and_cannot_be_changed_in_place():
    np.testing.assert_allclose(PANDA_READY_Q, [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398], atol=1e-6)
    with pytest.raises(ValueError, match="read-only"):
        PANDA_READY_Q[0] = 1.0


def test_offsets_move_gripper_poses_back_along_their_approach_and_straight_up():
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # approach (z) along world +x
    T[:3, 3] = [0.5, 0.1, 0.3]
    back = offset_along_approach(np.stack([T, T]), 0.1)  # a batch (2, 4, 4)
    np.testing.assert_allclose(back[:, :3, 3], [[0.4, 0.1, 0.3]] * 2, atol=1e-12)
    np.testing.assert_allclose(lift_pose(T)[:3, 3], [0.5, 0.1, 0.3 + LIFT_M], atol=1e-12)
    assert np.array_equal(back[0, :3, :3], T[:3, :3]) and np.array_equal(lift_pose(T)[:3, :3], T[:3, :3])
    assert T[0, 3] == 0.5  # the input is left alone
