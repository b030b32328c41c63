"""Rim candidates on a thin wall of known geometry: frames, depth below the rim, width, rejections."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.grasp_planner.frames import SamplerConfig
from services.grasp_planner.gripper import FRANKA_HAND
from services.grasp_planner.rim import lean_toward_horizontal, rim_candidates, wall_frames

UP = np.array([0.0, 0.0, 1.0])


def wall_cloud(tilt_deg: float = 0.0, height_m: float = 0.045, length_m: float = 0.10, step_m: float = 0.003):
    """The seen face of a thin wall standing on z = 0 along world y, leaning its top toward -x by
    ``tilt_deg`` (a pan's flaring wall seen from inside): points (N, 3) and normals (N, 3) toward +x/up."""
    a = np.radians(tilt_deg)
    s, u = np.meshgrid(np.arange(0.0, height_m / np.cos(a), step_m), np.arange(-length_m / 2, length_m / 2, step_m))
    s, u = s.ravel(), u.ravel()
    points = np.stack([-s * np.sin(a), u, s * np.cos(a)], axis=1)
    normals = np.tile([np.cos(a), 0.0, np.sin(a)], (len(points), 1))
    return points, normals


def test_wall_frames_close_through_the_wall_and_come_down_along_it():
    n = np.array([[np.cos(0.5), 0.0, np.sin(0.5)], [1.0, 0.0, 0.0]])
    R = wall_frames(n, UP)
    assert np.allclose(R[:, :, 1], n)
    assert np.allclose(np.einsum("eij,eik->ejk", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(R[1, :, 2], [0.0, 0.0, -1.0])  # vertical wall: straight down
    assert R[0, 2, 2] < 0 and abs(R[0, :, 2] @ n[0]) < 1e-9  # leaning wall: down, in its plane


def test_lean_toward_horizontal_turns_normals_by_at_most_the_lean():
    n = np.array([[np.cos(np.radians(50)), 0.0, np.sin(np.radians(50))], [0.0, 1.0, 0.0],
                  [np.cos(np.radians(10)), 0.0, -np.sin(np.radians(10))]])
    turned = lean_toward_horizontal(n, UP, np.radians(20))
    elevation = np.degrees(np.arcsin(turned @ UP))
    assert elevation == pytest.approx([30.0, 0.0, 0.0], abs=1e-9)  # 50 -> 30; horizontal stays; -10 -> 0
    assert np.allclose(np.linalg.norm(turned, axis=1), 1.0)


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_a_thin_wall_is_straddled_with_the_fingertips_below_its_rim(tilt_deg):
    config = replace(SamplerConfig(), rim_lean_deg=0.0)
    points, normals = wall_cloud(tilt_deg)
    mid = np.nonzero((np.abs(points[:, 1]) < 0.02) & (points[:, 2] > 0.015) & (points[:, 2] < 0.03))[0]
    rim = rim_candidates(points, normals, mid, UP, FRANKA_HAND, config)
    assert len(rim.width_m) == len(mid) and rim.n_width == rim.n_grip == 0
    top_z = points[:, 2].max()
    tips = rim.centre + FRANKA_HAND.tip_z_m * rim.rot[:, :, 2]
    # the fingertips go rim_grip_m below the rim along the wall
    assert np.allclose(top_z - tips[:, 2], config.rim_grip_m * np.cos(np.radians(tilt_deg)), atol=0.004)
    # centred on the wall (the seen face), closing through it, opened by the two margins
    assert np.allclose(rim.width_m, 2 * FRANKA_HAND.width_margin_m, atol=1e-6)
    face_offset = (rim.centre - points[mid]) @ normals[0]
    assert np.allclose(face_offset, 0.0, atol=1e-6)
    assert np.allclose(rim.approach_normal, -rim.rot[:, :, 2])


def test_a_leaning_wall_also_gets_a_less_tilted_hand_within_the_friction_cone():
    config = SamplerConfig()
    points, normals = wall_cloud(30.0)
    mid = np.nonzero((np.abs(points[:, 1]) < 0.02) & (points[:, 2] > 0.015) & (points[:, 2] < 0.03))[0]
    rim = rim_candidates(points, normals, mid, UP, FRANKA_HAND, config)
    closing_elevation = np.degrees(np.arcsin(rim.rot[:, :, 1] @ UP))
    along, leaned = np.isclose(closing_elevation, 30.0), np.isclose(closing_elevation, 10.0)
    assert along.sum() == len(mid) and 0 < leaned.sum() <= len(mid)
    # the leaned hand comes down nearer the vertical, and the face stays inside the friction cone
    assert np.all(-rim.rot[leaned, 2, 2] > -rim.rot[along, 2, 2].max())
    assert np.all(rim.rot[leaned, :, 1] @ normals[0] > 1 / np.sqrt(1 + config.mu**2))


def test_points_on_the_floor_and_a_solid_side_are_not_rims():
    config = SamplerConfig()
    points, normals = wall_cloud()
    # a floor point faces up: not a wall
    floor = rim_candidates(np.vstack([points, [[0.05, 0.0, 0.0]]]), np.vstack([normals, [[0.0, 0.0, 1.0]]]),
                           np.array([len(points)]), UP, FRANKA_HAND, config)
    assert floor.n_sampled == 0
    # a block 3 cm deep behind the face, its top seen: the piece between the pads is too deep for a wall
    depth, along = np.meshgrid(np.arange(0.003, 0.03, 0.003), np.arange(-0.05, 0.05, 0.003))
    top = np.stack([-depth.ravel(), along.ravel(), np.full(depth.size, points[:, 2].max())], axis=1)
    cloud = np.vstack([points, top])
    cloud_n = np.vstack([normals, np.tile(UP, (len(top), 1))])
    mid = np.nonzero((np.abs(points[:, 1]) < 0.02) & (points[:, 2] > 0.015) & (points[:, 2] < 0.03))[0]
    solid = rim_candidates(cloud, cloud_n, mid, UP, FRANKA_HAND, config)  # a vertical face: no leaned frames
    assert len(solid.width_m) == 0 and solid.n_width == len(mid)
