"""The bridge's plan source: where the open hand retreats to from the handover pose."""

from __future__ import annotations

import numpy as np

from services.robot_bridge.plan_source import retreat_poses
from shared.robot import RETREAT_OFFSET_M


def test_retreat_poses_back_off_then_toward_the_base_then_up():
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # approach (z) along world +x
    T[:3, 3] = [0.6, 0.0, 0.4]
    poses = retreat_poses(T)
    moves = [p[:3, 3] - T[:3, 3] for p in poses]
    np.testing.assert_allclose(moves[0], [-RETREAT_OFFSET_M, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(moves[1], [-RETREAT_OFFSET_M / 2, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(moves[2], [-RETREAT_OFFSET_M, 0.0, 0.0], atol=1e-12)  # toward the origin, level
    np.testing.assert_allclose(moves[3], [0.0, 0.0, RETREAT_OFFSET_M], atol=1e-12)
    assert all(np.array_equal(p[:3, :3], T[:3, :3]) for p in poses)
