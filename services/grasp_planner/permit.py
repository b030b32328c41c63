"""The workspace of a servo permit: where the robot bridge may steer the presentation itself.

The bridge follows the person's hand from the planned handover pose on (re-targeting, made on the
robot); the planner bounds it with a :class:`shared.wire.bridge.ServoPermit`: a sphere around the
planned TCP position, no larger than ``radius_m`` nor past the arm's reach from the shoulder, and a
floor that keeps the held object ``floor_clearance_m`` above the surface it was picked from (the
object's lowest point at grasp time) wherever it turns (the floor counts the object's farthest
point from the TCP below it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.robot import PANDA_MAX_REACH_M, PANDA_SHOULDER_M


@dataclass(frozen=True)
class PermitConfig:
    """``radius_m``: the sphere's radius before the reach clips it; ``min_radius_m``: a smaller one
    gives no permit (no room to follow); ``floor_clearance_m``: the object's least height above the
    surface; ``max_valid_for_s``: the longest permit signed, whatever the request asks."""

    radius_m: float = 0.25
    min_radius_m: float = 0.05
    floor_clearance_m: float = 0.05
    max_valid_for_s: float = 120.0


@dataclass(frozen=True)
class PermitWorkspace:
    """``centre_world`` (3,), ``radius_m`` and ``z_min_m`` (the TCP's floor) of a permit, m."""

    centre_world: np.ndarray
    radius_m: float
    z_min_m: float


def permit_workspace(T_present: np.ndarray, object_points_grasp: np.ndarray, T_world_grasp: np.ndarray,
                     config: PermitConfig | None = None) -> PermitWorkspace | None:
    """The workspace around the handover pose ``T_present`` (4, 4, TCP) for an object picked with
    the TCP at ``T_world_grasp`` (4, 4), its points ``object_points_grasp`` (N, 3) world at grasp
    time; ``None`` when the reach leaves less than ``min_radius_m`` or the pose itself is below the
    floor."""
    cfg = config or PermitConfig()
    points = np.asarray(object_points_grasp, dtype=np.float64).reshape(-1, 3)
    centre = np.asarray(T_present, dtype=np.float64)[:3, 3]
    radius = min(cfg.radius_m, PANDA_MAX_REACH_M - float(np.linalg.norm(centre - PANDA_SHOULDER_M)))
    if radius < cfg.min_radius_m or len(points) == 0:
        return None
    surface_z = float(points[:, 2].min())
    extent = float(np.linalg.norm(points - np.asarray(T_world_grasp)[:3, 3], axis=1).max())
    z_min = surface_z + cfg.floor_clearance_m + extent
    if centre[2] < z_min:
        return None
    return PermitWorkspace(centre.copy(), radius, z_min)
