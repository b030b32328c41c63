"""Single-view partial clouds of primitive objects standing on a table, with known geometry.

Used by the benchmark, the service's warm-up and the tests: points are sampled uniformly by area on
the object's surface (the face on the table excluded; all of a rod lying on it), and only those
facing the camera are kept (exact self-occlusion for convex shapes); normals are the true outward
normals, which face the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.grasp_planner.planning import GraspQuery

#: A camera 0.75 m from the origin side of the workspace at about 45 degrees elevation.
DEFAULT_CAMERA = np.array([0.0, -0.45, 0.55])


@dataclass(frozen=True)
class PartialCloud:
    points: np.ndarray  # (N, 3) float32
    normals: np.ndarray  # (N, 3) float32
    camera_position: np.ndarray  # (3,)


def _visible(points: np.ndarray, normals: np.ndarray, camera: np.ndarray, n_points: int,
             noise_m: float, rng: np.random.Generator) -> PartialCloud:
    facing = np.sum((camera - points) * normals, axis=1) > 0
    pts, nrm = points[facing], normals[facing]
    if len(pts) > n_points:
        keep = rng.choice(len(pts), n_points, replace=False)
        pts, nrm = pts[keep], nrm[keep]
    if noise_m > 0:
        pts = pts + rng.normal(0.0, noise_m, pts.shape)
    return PartialCloud(pts.astype(np.float32), nrm.astype(np.float32), np.asarray(camera, dtype=float))



def _face_samples(half: np.ndarray, axis: int, sign: float, n: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` uniform samples (n, 3) on the face ``axis``, ``sign`` of the centred box of half extents
    ``half`` (3,), with its outward normal (n, 3)."""
    p = rng.uniform(-half, half, (n, 3))
    p[:, axis] = sign * half[axis]
    nv = np.zeros((n, 3))
    nv[:, axis] = sign
    return p, nv

def box_cloud(size_m: tuple[float, float, float], centre_xy: tuple[float, float] = (0.5, 0.0),
              yaw_rad: float = 0.0, table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA,
              n_points: int = 3000, noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """A box of ``size_m`` (x, y, z) standing on the table at ``centre_xy``, turned by ``yaw_rad``."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size_m, dtype=float) / 2
    faces = [(axis, sign) for axis in range(3) for sign in (-1.0, 1.0) if not (axis == 2 and sign < 0)]
    areas = np.array([4 * np.prod(np.delete(half, axis)) for axis, _ in faces])
    n_total = 4 * n_points
    counts = rng.multinomial(n_total, areas / areas.sum())
    pts, nrm = [], []
    for (axis, sign), n in zip(faces, counts, strict=True):
        p, nv = _face_samples(half, axis, sign, n, rng)
        pts.append(p)
        nrm.append(nv)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m + half[2]])
    points = np.vstack(pts) @ rot.T + offset
    return _visible(points, np.vstack(nrm) @ rot.T, camera, n_points, noise_m, rng)


def box_on_table_query(n_points: int = 3000, noise_m: float = 0.001) -> GraspQuery:
    """The stage's standard query (its bench's and its warm-up's): a 6 x 4 x 10 cm box seen from
    45 degrees with about ``n_points`` points, its lower half the human's area (heat 1 there, 0 above),
    on the table z = 0."""
    from services.grasp_planner.planning import GraspQuery

    cloud = box_cloud((0.06, 0.04, 0.10), n_points=n_points, noise_m=noise_m)
    area = cloud.points[:, 2] < 0.05
    return GraspQuery(cloud.points, cloud.normals, area.astype(np.float32), area, cloud.camera_position,
                      table=(np.array([0.0, 0.0, 1.0]), 0.0))


def cylinder_cloud(radius_m: float, height_m: float, centre_xy: tuple[float, float] = (0.5, 0.0),
                   table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000,
                   noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """An upright cylinder (axis = world z) standing on the table at ``centre_xy``."""
    rng = np.random.default_rng(seed)
    side, cap = 2 * np.pi * radius_m * height_m, np.pi * radius_m**2
    n_total = 4 * n_points
    n_side = round(n_total * side / (side + cap))
    phi = rng.uniform(0, 2 * np.pi, n_side)
    side_n = np.stack([np.cos(phi), np.sin(phi), np.zeros(n_side)], axis=1)
    side_p = radius_m * side_n + np.stack([np.zeros(n_side), np.zeros(n_side),
                                           rng.uniform(0, height_m, n_side)], axis=1)
    n_cap = n_total - n_side
    rr = radius_m * np.sqrt(rng.uniform(0, 1, n_cap))
    th = rng.uniform(0, 2 * np.pi, n_cap)
    cap_p = np.stack([rr * np.cos(th), rr * np.sin(th), np.full(n_cap, height_m)], axis=1)
    cap_n = np.tile([0.0, 0.0, 1.0], (n_cap, 1))
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m])
    return _visible(np.vstack([side_p, cap_p]) + offset, np.vstack([side_n, cap_n]), camera, n_points,
                    noise_m, rng)


def rod_cloud(radius_m: float, length_m: float, centre_xy: tuple[float, float] = (0.5, 0.0), yaw_rad: float = 0.0,
              table_z_m: float = 0.0, camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000,
              noise_m: float = 0.0, seed: int = 0) -> PartialCloud:
    """A rod (a cylinder with its axis along x turned by ``yaw_rad``) lying on the table at ``centre_xy``."""
    rng = np.random.default_rng(seed)
    n_total = 4 * n_points
    phi = rng.uniform(0, 2 * np.pi, n_total)
    radial = np.stack([np.zeros(n_total), np.cos(phi), np.sin(phi)], axis=1)
    points = radius_m * radial + np.stack([rng.uniform(-length_m / 2, length_m / 2, n_total),
                                           np.zeros(n_total), np.zeros(n_total)], axis=1)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([centre_xy[0], centre_xy[1], table_z_m + radius_m])
    return _visible(points @ rot.T + offset, radial @ rot.T, camera, n_points, noise_m, rng)


# --------------------------------------------------------------------------------------------------
# composite tools with parts: a partial view by z-buffer, and the whole surface to check grasps on
# --------------------------------------------------------------------------------------------------

#: Surface samples per square metre of the composite tools' whole surface.
_DENSITY_PER_M2 = 2e6


@dataclass(frozen=True)
class PartsCloud:
    """A single view of a tool made of parts: ``cloud`` the seen points, ``part`` (N,) the part index
    of each; ``surface`` (S, 3) and ``surface_part`` (S,) dense samples of the whole surface, the
    unseen side included (what a grasp's closing region really holds)."""

    cloud: PartialCloud
    part: np.ndarray
    surface: np.ndarray
    surface_part: np.ndarray


def _rotation_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _box_surface(size_m: tuple[float, float, float], rot: np.ndarray, centre: np.ndarray,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples (and outward normals) of a box of ``size_m`` turned by ``rot`` about its
    centre, placed at ``centre``."""
    half = np.asarray(size_m, dtype=float) / 2
    pts, nrm = [], []
    for axis in range(3):
        area = 4 * np.prod(np.delete(half, axis))
        for sign in (-1.0, 1.0):
            n = max(int(rng.poisson(area * _DENSITY_PER_M2)), 1)
            p, nv = _face_samples(half, axis, sign, n, rng)
            pts.append(p)
            nrm.append(nv)
    return np.vstack(pts) @ rot.T + centre, np.vstack(nrm) @ rot.T


def _cylinder_surface(radius_m: float, z0_m: float, z1_m: float, centre_xy: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Samples of an upright cylinder between heights ``z0_m`` and ``z1_m``: side and both caps."""
    n_side = int(2 * np.pi * radius_m * (z1_m - z0_m) * _DENSITY_PER_M2)
    phi = rng.uniform(0, 2 * np.pi, n_side)
    radial = np.stack([np.cos(phi), np.sin(phi), np.zeros(n_side)], axis=1)
    side = radius_m * radial + np.stack([np.zeros(n_side), np.zeros(n_side), rng.uniform(z0_m, z1_m, n_side)], axis=1)
    n_cap = int(np.pi * radius_m**2 * _DENSITY_PER_M2)
    pts, nrm = [side], [radial]
    for z, sign in ((z0_m, -1.0), (z1_m, 1.0)):
        rr, th = radius_m * np.sqrt(rng.uniform(0, 1, n_cap)), rng.uniform(0, 2 * np.pi, n_cap)
        pts.append(np.stack([rr * np.cos(th), rr * np.sin(th), np.full(n_cap, z)], axis=1))
        nrm.append(np.tile([0.0, 0.0, sign], (n_cap, 1)))
    return np.vstack(pts) + np.array([centre_xy[0], centre_xy[1], 0.0]), np.vstack(nrm)


def _seen(parts: list[tuple[np.ndarray, np.ndarray, int]], camera: np.ndarray, yaw_rad: float,
          centre_xy: tuple[float, float], n_points: int, rng: np.random.Generator) -> PartsCloud:
    """The parts (points, normals, part index) in the tool's frame, turned by ``yaw_rad`` and put at
    ``centre_xy``; seen from ``camera``: facing it and not behind a nearer surface (z-buffer)."""
    from services.grasp_planner.cloud import ZBuffer

    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([centre_xy[0], centre_xy[1], 0.0])
    points = np.vstack([p for p, _, _ in parts]) @ rot.T + offset
    normals = np.vstack([n for _, n, _ in parts]) @ rot.T
    part = np.concatenate([np.full(len(p), k) for p, _, k in parts])
    facing = np.sum((camera - points) * normals, axis=1) > 0
    zbuf = ZBuffer.build(points[facing], camera, splat_m=0.001)
    seen = np.nonzero(facing & ~zbuf.occluded(points, 0.005))[0]
    if len(seen) > n_points:
        seen = rng.choice(seen, n_points, replace=False)
    cloud = PartialCloud(points[seen].astype(np.float32), normals[seen].astype(np.float32), np.asarray(camera, float))
    return PartsCloud(cloud, part[seen], points, part)


def flat_wrench_cloud(handle_length_m: float = 0.14, head_radius_m: float = 0.022, head_height_m: float = 0.013,
                      jaw_m: float = 0.02, yaw_rad: float = 0.0, centre_xy: tuple[float, float] = (0.5, 0.0),
                      camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000, seed: int = 0) -> PartsCloud:
    """An open-end wrench lying flat: part 0 a handle bar (2 cm wide, 6 mm high) along x ending at
    x = 0, part 1 a C-shaped head: a disc of ``head_radius_m`` and ``head_height_m`` centred
    0.7 radius beyond the handle's end, with a slot ``jaw_m`` wide cut in from its far side."""
    rng = np.random.default_rng(seed)
    handle = _box_surface((handle_length_m, 0.02, 0.006), np.eye(3), np.array([-handle_length_m / 2, 0.0, 0.003]), rng)
    cx = 0.7 * head_radius_m
    disc_p, disc_n = _cylinder_surface(head_radius_m, 0.0, head_height_m, np.array([cx, 0.0]), rng)
    slot_x0 = cx  # the slot runs from the disc's centre out through its far side
    in_slot = (disc_p[:, 0] > slot_x0) & (np.abs(disc_p[:, 1]) < jaw_m / 2)
    disc_p, disc_n = disc_p[~in_slot], disc_n[~in_slot]
    # the slot's walls and its bottom face, facing into the slot
    walls_p, walls_n = _box_surface((2 * head_radius_m, jaw_m, head_height_m), np.eye(3),
                                    np.array([slot_x0 + head_radius_m, 0.0, head_height_m / 2]), rng)
    keep = (np.hypot(walls_p[:, 0] - cx, walls_p[:, 1]) < head_radius_m) & (np.abs(walls_n[:, 2]) < 0.5) & (
        walls_n[:, 0] < 0.5)
    walls_p, walls_n = walls_p[keep], -walls_n[keep]
    parts = [(handle[0], handle[1], 0), (np.vstack([disc_p, walls_p]), np.vstack([disc_n, walls_n]), 1)]
    return _seen(parts, camera, yaw_rad, centre_xy, n_points, rng)


def flat_spatula_cloud(handle_length_m: float = 0.15, neck_height_m: float = 0.025, blade_length_m: float = 0.10,
                       blade_width_m: float = 0.08, neck_width_m: float = 0.035, neck_length_m: float = 0.025,
                       yaw_rad: float = 0.0, centre_xy: tuple[float, float] = (0.5, 0.0),
                       camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000, seed: int = 0) -> PartsCloud:
    """A spatula resting on its handle's end and its blade's tip, the neck (x = 0) raised
    ``neck_height_m``: part 0 a handle bar (2 cm wide, 8 mm thick) rising from the table to the neck;
    part 1 a 1.8 mm blade falling from the neck to the table, ``neck_width_m`` wide over its first
    ``neck_length_m``, then ``blade_width_m``."""
    rng = np.random.default_rng(seed)
    t_handle, t_blade = 0.008, 0.0018
    rise = np.arctan2(neck_height_m, handle_length_m)
    mid = np.array([-handle_length_m / 2, 0.0, neck_height_m / 2 + t_handle / 2])
    handle = _box_surface((np.hypot(handle_length_m, neck_height_m), 0.02, t_handle), _rotation_y(rise), mid, rng)
    fall = np.arctan2(neck_height_m, neck_length_m + blade_length_m)
    rot = _rotation_y(-fall)
    along = np.array([np.cos(fall), 0.0, -np.sin(fall)])
    top = np.array([0.0, 0.0, neck_height_m + t_blade / 2])
    pieces = []
    for start, length, width in ((0.0, neck_length_m, neck_width_m), (neck_length_m, blade_length_m, blade_width_m)):
        pieces.append(_box_surface((length, width, t_blade), rot, top + (start + length / 2) * along, rng))
    blade = (np.vstack([p for p, _ in pieces]), np.vstack([n for _, n in pieces]))
    return _seen([(handle[0], handle[1], 0), (blade[0], blade[1], 1)], camera, yaw_rad, centre_xy, n_points, rng)


def standing_flashlight_cloud(head_height_m: float = 0.055, head_radius_m: float = 0.02, body_height_m: float = 0.11,
                              body_radius_m: float = 0.013, centre_xy: tuple[float, float] = (0.5, 0.0),
                              camera: np.ndarray = DEFAULT_CAMERA, n_points: int = 3000, seed: int = 0) -> PartsCloud:
    """A flashlight standing on its lens: part 0 the body (a cylinder of ``body_radius_m``) on top of
    part 1, the head (a wider cylinder of ``head_height_m``) standing on the table."""
    rng = np.random.default_rng(seed)
    centre = np.zeros(2)
    head = _cylinder_surface(head_radius_m, 0.0, head_height_m, centre, rng)
    body = _cylinder_surface(body_radius_m, head_height_m, head_height_m + body_height_m, centre, rng)
    covered = (head[0][:, 2] > head_height_m - 1e-9) & (np.hypot(head[0][:, 0], head[0][:, 1]) < body_radius_m)
    low_cap = body[0][:, 2] < head_height_m + 1e-9
    return _seen([(body[0][~low_cap], body[1][~low_cap], 0), (head[0][~covered], head[1][~covered], 1)], camera,
                 0.0, centre_xy, n_points, rng)
