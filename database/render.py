"""Synthetic RGB-D scenes by ray casting (open3d ``RaycastingScene``): tools on a table seen by a
RealSense-like camera, with sensor effects and per-pixel ground truth.

World frame = robot base (x forward, y left, z up). The table top is the plane
``z = Table.height_m`` (default 0: a Panda mounted on the table); objects stand in front of the
robot around ``Table.centre_xy_m``. Cameras look down at them from 0.4-1.0 m, from the robot's
side of the table, with OpenCV camera axes (x right, y down, z forward).

Depth effects (:class:`SensorNoise`): Gaussian noise growing with the square of the depth, 1 mm
quantisation, dropouts at grazing incidence and at depth edges, random speckle dropouts, and a
minimum / maximum range. Ground truth (instance ids, part ids, the object mask) is that of the
noise-free ray hits; a pixel's part is that of the hit triangle's nearest vertex.
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from database.shapes import LabelledMesh, generate, resting_pose
from database.shapes.mesh import vertex_normals
from shared.scene import Scene, SceneObject


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics; the defaults are a RealSense D435 colour stream at 640x480."""

    width: int = 640
    height: int = 480
    fx: float = 615.0
    fy: float = 615.0
    cx: float = 320.0
    cy: float = 240.0

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SensorNoise:
    """Depth-sensor effects. ``sigma(z) = sigma_0_m + sigma_z2 * z^2`` metres."""

    sigma_0_m: float = 0.0005
    sigma_z2: float = 0.0015
    quantum_m: float = 0.001
    grazing_cos: tuple[float, float] = (0.12, 0.3)  # drop below the first, ramp up to the second
    edge_jump_m: float = 0.02
    edge_dropout: float = 0.5
    speckle_dropout: float = 0.003
    range_m: tuple[float, float] = (0.15, 3.0)
    rgb_noise: float = 2.0  # grey levels

    def sigma_m(self, z_m: np.ndarray) -> np.ndarray:
        return self.sigma_0_m + self.sigma_z2 * z_m ** 2


@dataclass(frozen=True)
class Table:
    """A table top in the world frame: height, centre of the workspace, size."""

    height_m: float = 0.0
    centre_xy_m: tuple[float, float] = (0.55, 0.0)
    size_m: tuple[float, float] = (1.2, 1.4)
    thickness_m: float = 0.03


@dataclass
class PlacedObject:
    """A mesh placed in the world; ``colours`` (P, 3) RGB in [0, 1] per part."""

    name: str
    mesh: LabelledMesh
    T_world_object: np.ndarray
    colours: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def look_at(eye_m: np.ndarray, target_m: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0),
            roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) ``T_world_camera`` of a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    eye, target = np.asarray(eye_m, float), np.asarray(target_m, float)
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:  # looking straight along up: any right will do
        right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, forward], axis=1)
    T[:3, 3] = eye
    return T


def sample_camera_pose(rng: np.random.Generator, target_m: np.ndarray,
                       distance_m: tuple[float, float] = (0.4, 1.0),
                       elevation_deg: tuple[float, float] = (40.0, 85.0),
                       azimuth_deg: tuple[float, float] = (-70.0, 70.0)) -> np.ndarray:
    """A random plausible robot-camera pose looking down at ``target``: from the robot's side
    (azimuth 0 = from -x, the robot base), ``distance`` away, ``elevation`` above the table."""
    d = rng.uniform(*distance_m)
    el = np.radians(rng.uniform(*elevation_deg))
    az = np.radians(rng.uniform(*azimuth_deg))
    offset = d * np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)])
    aim = np.asarray(target_m, float) + rng.normal(0.0, 0.02, 3) * [1, 1, 0]
    return look_at(aim + offset, aim, roll_rad=rng.normal(0.0, np.radians(4.0)))


def part_colours(rng: np.random.Generator, n_parts: int) -> np.ndarray:
    """(P, 3) distinct, saturated part colours around a random hue."""
    hue = rng.random()
    out = []
    for k in range(n_parts):
        h = (hue + k * rng.uniform(0.25, 0.45)) % 1.0
        out.append(colorsys.hsv_to_rgb(h, rng.uniform(0.45, 0.85), rng.uniform(0.45, 0.9)))
    return np.array(out)


def _cells(points_xy: np.ndarray, cell_m: float) -> set[tuple[int, int]]:
    """Grid cells of size ``cell_m`` the points fall in."""
    return set(map(tuple, np.unique(np.floor(points_xy / cell_m).astype(np.int64), axis=0).tolist()))


def _dilate(cells: set[tuple[int, int]], k: int) -> set[tuple[int, int]]:
    return {(a + dx, b + dy) for a, b in cells for dx in range(-k, k + 1) for dy in range(-k, k + 1)}


def place_on_table(meshes: Sequence[LabelledMesh], rng: np.random.Generator, table: Table = Table(),
                   spread_m: float = 0.12, gap_m: float = 0.015, max_tries: int = 100) -> list[PlacedObject]:
    """Put the meshes in their resting pose at random yaw and position on the table (within
    ``spread_m`` of its centre, widened when crowded), at least about ``gap_m`` apart."""
    placed: list[PlacedObject] = []
    occupied: set[tuple[int, int]] = set()
    cell = 0.005
    for i, mesh in enumerate(meshes):
        rest = resting_pose(mesh)
        for attempt in range(max_tries):
            spread = (spread_m if len(meshes) > 1 else 0.04) * (1.0 + attempt / 20)
            yaw = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(yaw), np.sin(yaw)
            T = np.eye(4)
            T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            T = T @ rest
            world = mesh.vertices @ T[:3, :3].T + T[:3, 3]
            xy = np.asarray(table.centre_xy_m) + rng.uniform(-spread, spread, 2)
            T[:3, 3] += [xy[0] - (world[:, 0].max() + world[:, 0].min()) / 2,
                         xy[1] - (world[:, 1].max() + world[:, 1].min()) / 2, table.height_m]
            cells = _cells((mesh.vertices @ T[:3, :3].T + T[:3, 3])[:, :2], cell)
            if not cells & occupied:
                break
        else:
            raise ValueError(f"could not place {len(meshes)} objects apart on the table in {max_tries} tries")
        occupied |= _dilate(cells, int(np.ceil(gap_m / cell)))
        placed.append(PlacedObject(f"{mesh.object_class}-{i}", mesh, T, part_colours(rng, len(mesh.part_names))))
    return placed


def _table_mesh(table: Table) -> tuple[np.ndarray, np.ndarray]:
    sx, sy = table.size_m
    cx, cy = table.centre_xy_m
    x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
    z1, z0 = table.height_m, table.height_m - table.thickness_m
    v = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)])
    f = np.array([[4, 5, 7], [4, 7, 6], [0, 3, 1], [0, 2, 3], [0, 1, 5], [0, 5, 4],
                  [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
    return v, f


def _table_albedo(points: np.ndarray, rng_phase: float) -> np.ndarray:
    """A light wood grain: stripes along x, slow waviness."""
    x, y = points[:, 0], points[:, 1]
    grain = 0.5 + 0.5 * np.sin(90.0 * (y + 0.01 * np.sin(25.0 * x + rng_phase)) + rng_phase)
    base = np.array([0.62, 0.48, 0.33])
    return base[None] * (0.85 + 0.15 * grain[:, None])


def _edge_mask(depth: np.ndarray, jump_m: float) -> np.ndarray:
    """(H, W) bool: pixels beside a depth jump larger than ``jump_m`` (or a no-return pixel)."""
    d = np.where(np.isfinite(depth), depth, 0.0)
    pad = np.pad(d, 1, mode="edge")
    h, w = d.shape
    neigh = np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    return (neigh.max(0) - neigh.min(0)) > jump_m


def render(objects: Sequence[PlacedObject], T_world_camera: np.ndarray, camera: Camera = Camera(),
           table: Table = Table(), noise: SensorNoise | None = SensorNoise(), seed: int = 0,
           light_dir: Sequence[float] = (0.3, -0.4, 1.0)) -> Scene:
    """Ray-cast ``objects`` on ``table`` from ``T_world_camera``. ``noise=None`` gives exact depth.
    The returned scene's ``mask`` is the first object's silhouette."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    rc = o3d.t.geometry.RaycastingScene()
    tv, tf = _table_mesh(table)
    table_id = rc.add_triangles(o3d.core.Tensor(tv.astype(np.float32)), o3d.core.Tensor(tf.astype(np.uint32)))
    ids, world_meshes = {}, []
    for k, obj in enumerate(objects, start=1):
        v = obj.mesh.vertices @ obj.T_world_object[:3, :3].T + obj.T_world_object[:3, 3]
        world_meshes.append(v)
        gid = rc.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                               o3d.core.Tensor(obj.mesh.faces.astype(np.uint32)))
        ids[gid] = k

    h, w = camera.height, camera.width
    u, v_pix = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    dirs_cam = np.stack([(u - camera.cx) / camera.fx, (v_pix - camera.cy) / camera.fy, np.ones_like(u)], -1)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    dirs = dirs_cam.reshape(-1, 3) @ R.T
    rays = np.concatenate([np.broadcast_to(t, dirs.shape), dirs], axis=1).astype(np.float32)
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy().astype(np.float64)
    geom = hit["geometry_ids"].numpy().astype(np.int64)
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    uvs = hit["primitive_uvs"].numpy().astype(np.float64)
    normals = hit["primitive_normals"].numpy().astype(np.float64)
    has_hit = np.isfinite(t_hit)
    z_true = np.where(has_hit, t_hit, 0.0)  # direction has unit z in the camera: t is the depth

    instance = np.zeros(h * w, np.int32)
    part = np.full(h * w, -1, np.int32)
    shading_normals = normals.copy()  # smooth (interpolated vertex normals) on the objects
    for gid, k in ids.items():
        sel = np.nonzero(geom == gid)[0]
        instance[sel] = k
        mesh = objects[k - 1].mesh
        tri = mesh.faces[prim[sel]]
        bary = np.stack([1 - uvs[sel, 0] - uvs[sel, 1], uvs[sel, 0], uvs[sel, 1]], axis=1)
        part[sel] = mesh.part_labels[tri[np.arange(len(sel)), np.argmax(bary, axis=1)]]
        vn = vertex_normals(world_meshes[k - 1], mesh.faces)
        shading_normals[sel] = np.einsum("nk,nkj->nj", bary, vn[tri])

    # shading: albedo x (ambient + diffuse x shadow) + a little specular
    # misses (t_hit = inf) at the origin, without computing inf * 0
    points = np.where(has_hit[:, None], t[None] + np.where(has_hit, t_hit, 0.0)[:, None] * dirs, 0.0)
    unit_dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    shading_normals /= np.maximum(np.linalg.norm(shading_normals, axis=1, keepdims=True), 1e-12)
    n = np.where(((shading_normals * unit_dirs).sum(1) > 0)[:, None], -shading_normals, shading_normals)
    light = np.asarray(light_dir, float)
    light /= np.linalg.norm(light)
    albedo = np.full((h * w, 3), 0.55)  # background wall
    on_table = geom == table_id
    albedo[on_table] = _table_albedo(points[on_table], rng.uniform(0, 2 * np.pi))
    for k, obj in enumerate(objects, start=1):
        sel = instance == k
        albedo[sel] = obj.colours[part[sel]] if len(obj.colours) else 0.6
    shadow = np.ones(h * w)
    lit = np.nonzero(has_hit)[0]
    facing = np.where(((normals * unit_dirs).sum(1) > 0)[:, None], -normals, normals)
    srays = np.concatenate([points[lit] + 1e-4 * facing[lit], np.broadcast_to(light, (len(lit), 3))], 1)
    shadow_hit = np.isfinite(rc.cast_rays(o3d.core.Tensor(srays.astype(np.float32)))["t_hit"].numpy())
    shadow[lit[shadow_hit]] = 0.35
    diffuse = np.clip(n @ light, 0.0, 1.0) * shadow
    half = light[None] - unit_dirs
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    spec = 0.25 * np.clip((n * half).sum(1), 0, 1) ** 40 * shadow * (instance > 0)
    colour = albedo * (0.35 + 0.65 * diffuse[:, None]) + spec[:, None]
    colour = np.where(has_hit[:, None], colour, 0.55)

    depth = z_true.copy()
    if noise is not None:
        rgb_f = colour * 255.0 + rng.normal(0.0, noise.rgb_noise, colour.shape)
        cos_inc = np.abs((normals * unit_dirs).sum(1))
        lo, hi = noise.grazing_cos
        p_graze = np.clip((hi - cos_inc) / (hi - lo), 0.0, 1.0)
        drop = rng.random(h * w) < p_graze
        drop |= _edge_mask(z_true.reshape(h, w), noise.edge_jump_m).ravel() & (rng.random(h * w) < noise.edge_dropout)
        drop |= rng.random(h * w) < noise.speckle_dropout
        depth = depth + rng.normal(0.0, 1.0, h * w) * noise.sigma_m(depth)
        depth = np.round(depth / noise.quantum_m) * noise.quantum_m
        drop |= (depth < noise.range_m[0]) | (depth > noise.range_m[1])
        depth[drop | ~has_hit] = 0.0
    else:
        rgb_f = colour * 255.0
    rgb = np.clip(rgb_f, 0, 255).astype(np.uint8).reshape(h, w, 3)
    instance_img = instance.reshape(h, w)
    scene_objects = [SceneObject(o.name, o.mesh.object_class, o.mesh.part_names, o.T_world_object.copy())
                     for o in objects]
    return Scene(rgb=rgb, depth=depth.reshape(h, w).astype(np.float32), K=camera.K,
                 T_world_camera=np.asarray(T_world_camera, float), mask=instance_img == 1 if objects else None,
                 instance_ids=instance_img, part_ids=part.reshape(h, w), objects=scene_objects,
                 meta={"table_height_m": table.height_m, "renderer": "database.render",
                       "seeds": [o.mesh.seed for o in objects], "noise": noise is not None})


def random_scene(object_classes: Sequence[str], seed: int, camera: Camera = Camera(), table: Table = Table(),
                 noise: SensorNoise | None = SensorNoise(), shape_seeds: Sequence[int] | None = None) -> Scene:
    """Generate the objects (shape seeds from ``seed`` unless given), place them on the table and
    render them from a random camera pose; the same arguments give the same scene."""
    rng = np.random.default_rng([seed, 0x5CE7E])
    drawn = [int(s) for s in rng.integers(0, 2**31, len(object_classes))]
    seeds = list(shape_seeds) if shape_seeds is not None else drawn
    meshes = [generate(c, s) for c, s in zip(object_classes, seeds, strict=True)]
    objects = place_on_table(meshes, rng, table)
    centres = [o.T_world_object[:3, 3] for o in objects]
    target = np.mean(centres, axis=0) if centres else np.array([*table.centre_xy_m, table.height_m])
    target[2] = table.height_m + 0.02
    T_wc = sample_camera_pose(rng, target)
    return render(objects, T_wc, camera, table, noise, seed=int(rng.integers(0, 2**31)))


def save_scene_png(scene: Scene, path: str, title: str = "") -> None:
    """RGB, depth and part labels side by side (matplotlib Agg), for a person to check a scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 3 if scene.part_ids is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.4))
    axes[0].imshow(scene.rgb)
    axes[0].set_title("RGB")
    depth = np.where(scene.valid_depth(), scene.depth, np.nan)
    im = axes[1].imshow(depth, cmap="viridis")
    axes[1].set_title(f"depth (m), {100 * (1 - scene.valid_depth().mean()):.1f} % no return")
    fig.colorbar(im, ax=axes[1], fraction=0.046, pad=0.04)
    if scene.part_ids is not None and scene.instance_ids is not None:
        # one colour per (object, part); background black
        label = np.zeros(scene.shape, np.int32)
        names = ["background"]
        for k, obj in enumerate(scene.objects, start=1):
            for p, part_name in enumerate(obj.part_names):
                label[(scene.instance_ids == k) & (scene.part_ids == p)] = len(names)
                names.append(f"{obj.name}: {part_name}")
        from matplotlib.colors import ListedColormap

        cmap = ListedColormap([(0.0, 0.0, 0.0), *plt.get_cmap("tab10").colors[: max(len(names) - 1, 1)]])
        axes[2].imshow(label, cmap=cmap, vmin=-0.5, vmax=cmap.N - 0.5, interpolation="nearest")
        axes[2].set_title("parts")
        handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(1, len(names))]
        axes[2].legend(handles, names[1:], loc="lower right", fontsize=7, framealpha=0.8)
    for ax in axes:
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
