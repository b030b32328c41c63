"""The scene file format: one RGB-D frame with its camera, as a ``.npz`` (numpy only).

Keys (``numpy.savez_compressed``; loaded with ``allow_pickle=False``):

=================  ===============  ==========================================================
key                dtype, shape     meaning
=================  ===============  ==========================================================
``rgb``            uint8 (H, W, 3)  colour image, RGB order
``depth``          float32 (H, W)   metres along the optical axis (z); 0 or NaN = no return
``K``              float (3, 3)     pinhole intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``
``T_world_camera`` float (4, 4)     optional; camera pose in the world (robot base) frame,
                                    OpenCV camera axes (x right, y down, z forward);
                                    identity when absent
``mask``           bool (H, W)      optional; the object of interest, given with the frame
=================  ===============  ==========================================================

Optional ground truth, written by the renderer (``database.render``):

=================  ===============  ==========================================================
``instance_ids``   int32 (H, W)     0 = no object (table, background), k = object k (1-based)
``part_ids``       int32 (H, W)     -1 = no object, else an index into that object's parts
``meta_json``      str (0-d)        JSON: ``{"objects": [{"name", "object_class",
                                    "part_names", "T_world_object"}], ...}``
=================  ===============  ==========================================================

:func:`load_scene` refuses a bad file with a :class:`SceneError` that says what is wrong.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shared.errors import DefaultCodedError, ErrorCode

if TYPE_CHECKING:
    from shared.wire.common import Frame

_ROTATION_TOL = 1e-4


class SceneError(DefaultCodedError, ValueError):
    """A scene file or array that does not follow the format; the message says what and how."""

    default_code = ErrorCode.INVALID_ARGUMENT


@dataclass(frozen=True)
class SceneObject:
    """Ground truth of one object in a rendered scene. ``T_world_object`` (4, 4) maps the
    object's canonical frame (``database.shapes``) to the world."""

    name: str
    object_class: str
    part_names: tuple[str, ...]
    T_world_object: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass
class Scene:
    """One RGB-D frame (see the module docstring for units and conventions)."""

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    mask: np.ndarray | None = None
    instance_ids: np.ndarray | None = None
    part_ids: np.ndarray | None = None
    objects: list[SceneObject] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_scene(self)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return self.depth.shape  # type: ignore[return-value]

    def valid_depth(self) -> np.ndarray:
        """(H, W) bool: pixels with a depth return."""
        return valid_depth_mask(self.depth)

    def points_camera(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) float64 camera-frame points of the valid pixels (inside ``mask``), row-major."""
        return depth_to_points(self.depth, self.K, mask)

    def points_world(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) float64 world-frame points of the valid pixels (inside ``mask``), row-major."""
        return transform_points(self.T_world_camera, self.points_camera(mask))


# ---- validation ------------------------------------------------------------------------------


def _check_image(name: str, a: np.ndarray, dtype: str, hw: tuple[int, int] | None, channels: int | None) -> None:
    if not isinstance(a, np.ndarray):
        raise SceneError(f"{name} must be a numpy array, got {type(a).__name__}")
    if a.dtype != np.dtype(dtype):
        raise SceneError(f"{name} must be {dtype}, got {a.dtype}")
    want_ndim = 2 if channels is None else 3
    if a.ndim != want_ndim or (channels is not None and a.shape[2] != channels):
        want = "(H, W)" if channels is None else f"(H, W, {channels})"
        raise SceneError(f"{name} must have shape {want}, got {a.shape}")
    if hw is not None and a.shape[:2] != hw:
        raise SceneError(f"{name} shape {a.shape[:2]} does not match depth {hw}")


def check_rigid(T: np.ndarray, name: str = "T_world_camera") -> None:
    """Raise :class:`SceneError` unless ``T`` is a finite (4, 4) rigid transform."""
    T = np.asarray(T)
    if T.shape != (4, 4):
        raise SceneError(f"{name} must be (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise SceneError(f"{name} has NaN or infinite entries")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise SceneError(f"{name} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOL or np.linalg.det(R) < 0:
        raise SceneError(f"{name} is not rigid: its 3x3 block is not a rotation (scale, shear or mirror)")


def check_intrinsics(K: np.ndarray, hw: tuple[int, int] | None = None) -> None:
    """Raise :class:`SceneError` unless ``K`` is a finite pinhole matrix with positive focal lengths."""
    K = np.asarray(K)
    if K.shape != (3, 3):
        raise SceneError(f"K must be (3, 3), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SceneError("K has NaN or infinite entries")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SceneError(f"K focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise SceneError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if hw is not None:
        h, w = hw
        if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
            raise SceneError(f"K principal point ({K[0, 2]}, {K[1, 2]}) lies outside the {w}x{h} image")


def validate_scene(scene: Scene) -> None:
    """Raise :class:`SceneError` naming the first problem of ``scene``."""
    if not isinstance(scene.depth, np.ndarray) or scene.depth.ndim != 2:
        shape = getattr(scene.depth, "shape", None)
        raise SceneError(f"depth must have shape (H, W), got {shape}")
    hw = scene.depth.shape
    _check_image("depth", scene.depth, "float32", None, None)
    _check_image("rgb", scene.rgb, "uint8", hw, 3)
    d = scene.depth
    if np.isinf(d).any():
        raise SceneError("depth has infinite values; use 0 or NaN for no return")
    if (d < 0).any():
        raise SceneError(f"depth has negative values (min {np.nanmin(d):.3f} m); use 0 or NaN for no return")
    if not valid_depth_mask(d).any():
        raise SceneError("depth has no valid pixel (all zero or NaN)")
    check_intrinsics(scene.K, hw)
    check_rigid(scene.T_world_camera)
    if scene.mask is not None:
        _check_image("mask", scene.mask, "bool", hw, None)
    if scene.instance_ids is not None:
        _check_image("instance_ids", scene.instance_ids, "int32", hw, None)
        if scene.instance_ids.min() < 0 or scene.instance_ids.max() > len(scene.objects):
            raise SceneError(f"instance_ids must lie in [0, {len(scene.objects)}] (one id per object)")
    if scene.part_ids is not None:
        _check_image("part_ids", scene.part_ids, "int32", hw, None)
    for obj in scene.objects:
        check_rigid(obj.T_world_object, f"T_world_object of {obj.name}")


# ---- files ----------------------------------------------------------------------------------

_REQUIRED = ("rgb", "depth", "K")
_KNOWN = (*_REQUIRED, "T_world_camera", "mask", "instance_ids", "part_ids", "meta_json")


def save_scene(path: str | Path, scene: Scene) -> Path:
    """Write ``scene`` as a compressed ``.npz`` (the suffix is added if missing)."""
    validate_scene(scene)
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz")
    arrays: dict[str, np.ndarray] = {
        "rgb": scene.rgb, "depth": scene.depth, "K": np.asarray(scene.K, np.float64),
        "T_world_camera": np.asarray(scene.T_world_camera, np.float64),
    }
    for key in ("mask", "instance_ids", "part_ids"):
        if getattr(scene, key) is not None:
            arrays[key] = getattr(scene, key)
    if scene.objects or scene.meta:
        meta = dict(scene.meta)
        meta["objects"] = [
            {"name": o.name, "object_class": o.object_class, "part_names": list(o.part_names),
             "T_world_object": np.asarray(o.T_world_object).tolist()} for o in scene.objects]
        arrays["meta_json"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


#: The largest depth image :func:`load_scene` reads (pixels): 8192 x 8192.
MAX_PIXELS = 1 << 26
#: Per key: the dtype kinds it may have (and how to say so) and its shape, checked from the ``.npy``
#: headers before anything is loaded (exact dtypes and sizes are checked after, by :func:`validate_scene`).
_HEADER_RULES: dict[str, tuple[str, str, str]] = {
    "rgb": ("u", "uint8", "(H, W, 3)"), "depth": ("f", "float32", "(H, W)"), "K": ("f", "a float array", "(3, 3)"),
    "T_world_camera": ("fiu", "a numeric array", "(4, 4)"), "mask": ("b", "bool", "(H, W)"),
    "instance_ids": ("iu", "int32", "(H, W)"), "part_ids": ("iu", "int32", "(H, W)"),
    "meta_json": ("U", "a JSON string", "()")}
#: The keys of a scene that travel in a wire frame (``scene_to_frame``).
_FRAME_KEYS = ("rgb", "depth", "K", "T_world_camera", "mask")


def read_npz_header(path: str | Path) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """``{key: (dtype, shape)}`` of every array in an ``.npz``, read from the ``.npy`` headers inside
    the zip without loading (or decompressing) any array; raises :class:`SceneError`."""
    path = Path(path)
    out: dict[str, tuple[np.dtype, tuple[int, ...]]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    elif version == (2, 0):
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                    else:
                        raise SceneError(f"{path}: {info.filename} is .npy format {version}, not 1.0 or 2.0")
                out[info.filename[:-4]] = (dtype, tuple(shape))
    except SceneError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, NotImplementedError) as exc:
        raise SceneError(f"{path}: not a readable .npz scene file ({exc})") from None
    return out


def _check_header(path: Path, header: dict[str, tuple[np.dtype, tuple[int, ...]]],
                  max_frame_bytes: int | None) -> None:
    missing = [k for k in _REQUIRED if k not in header]
    if missing:
        raise SceneError(f"{path}: missing key(s) {', '.join(missing)} (a scene needs rgb, depth, K)")
    for key, (kinds, dtype_text, shape_text) in _HEADER_RULES.items():
        if key not in header:
            continue
        dtype, shape = header[key]
        if dtype.kind not in kinds or dtype.hasobject:
            raise SceneError(f"{path}: {key} must be {dtype_text}, got {dtype}")
        if len(shape) != len(shape_text.strip("()").split(", ")) - (shape_text == "()"):  # the rank
            raise SceneError(f"{path}: {key} must have shape {shape_text}, got {shape}")
    h, w = header["depth"][1]
    if h * w > MAX_PIXELS:
        raise SceneError(f"{path}: a {w}x{h} depth image has {h * w} pixels, more than the {MAX_PIXELS} a scene "
                         "may have; not loaded")
    frame_bytes = sum(header[k][0].itemsize * int(np.prod(header[k][1])) for k in _FRAME_KEYS if k in header)
    if max_frame_bytes is not None and frame_bytes > max_frame_bytes:
        raise SceneError(f"{path}: a {w}x{h} frame is {frame_bytes / 2**20:.1f} MiB, more than the "
                         f"{max_frame_bytes / 2**20:.0f} MiB a frame may carry on the bus; not loaded")


def load_scene(path: str | Path, *, max_frame_bytes: int | None = None) -> Scene:
    """Read and validate a scene file; raises :class:`SceneError` with the reason on a bad file.

    The ``.npy`` headers are checked first (keys, dtypes, ranks, at most :data:`MAX_PIXELS` and, with
    ``max_frame_bytes``, a wire frame no larger than that), so an oversize or malformed file is refused
    before any array is loaded."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such scene file")
    _check_header(path, read_npz_header(path), max_frame_bytes)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in _KNOWN if k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error) as exc:
        raise SceneError(f"{path}: not a readable .npz scene file ({exc})") from exc
    try:
        meta = _meta(data)
        objects = [SceneObject(str(o["name"]), str(o["object_class"]), tuple(map(str, o["part_names"])),
                               np.asarray(o["T_world_object"], np.float64)) for o in meta.pop("objects", [])]
        return Scene(rgb=data["rgb"], depth=data["depth"], K=data["K"].astype(np.float64),
                     T_world_camera=data.get("T_world_camera", np.eye(4)).astype(np.float64),
                     mask=data.get("mask"), instance_ids=data.get("instance_ids"), part_ids=data.get("part_ids"),
                     objects=objects, meta=meta)
    except SceneError as exc:
        raise SceneError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneError(f"{path}: malformed meta_json objects ({type(exc).__name__}: {exc})") from None


def _meta(data: dict[str, np.ndarray]) -> dict[str, Any]:
    """The ``meta_json`` object (``{}`` without one); raises :class:`SceneError`."""
    if "meta_json" not in data:
        return {}
    try:
        meta = json.loads(str(data["meta_json"]))
    except json.JSONDecodeError as exc:
        raise SceneError(f"meta_json is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("objects", []), list):
        raise SceneError(f"meta_json must be a JSON object with an 'objects' list, got {str(data['meta_json'])[:60]!r}")
    return meta


# ---- geometry -------------------------------------------------------------------------------


def valid_depth_mask(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: finite, positive depth."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0)


def depth_to_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Back-project the valid pixels of ``depth`` (H, W) metres (inside ``mask`` if given) to
    (N, 3) float64 camera-frame points, in row-major pixel order. Pixel (u, v) is at the pixel
    centre convention of OpenCV: x = (u - cx - s (v - cy) / fy) z / fx, y = (v - cy) z / fy.

    Each row's and each column's ray is computed once and the points are written in place: the
    (N, 3) result, two pixel-index arrays and two (N,) temporaries; a stack of separately computed
    columns made twice the memory (and its page faults) on a 640x480 frame."""
    valid = valid_depth_mask(depth)
    if mask is not None:
        valid &= mask
    v, u = np.nonzero(valid)
    fx, s, cx, fy, cy = (float(K[0, 0]), float(K[0, 1]), float(K[0, 2]), float(K[1, 1]), float(K[1, 2]))
    ray_y = (np.arange(depth.shape[0]) - cy) / fy  # (H,) y / z of each row
    ray_x = (np.arange(depth.shape[1]) - cx) / fx  # (W,) x / z of each column, without skew
    points = np.empty((len(v), 3))
    z = points[:, 2]
    z[:] = depth[v, u]
    np.multiply(ray_y[v], z, out=points[:, 1])
    x_over_z = ray_x[u] if s == 0.0 else ray_x[u] - (s / fx) * ray_y[v]
    np.multiply(x_over_z, z, out=points[:, 0])
    return points


def project_points(points_camera: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) float64 pixel coordinates (u, v) of camera-frame points (N, 3) with z > 0."""
    p = np.asarray(points_camera, np.float64)
    uvw = p @ np.asarray(K, np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]


# ---- wire ----------------------------------------------------------------------------------


def scene_to_frame(scene: Scene, stamp_ns: int = 0, camera: str = "camera") -> Frame:
    """The wire :class:`shared.wire.common.Frame` of a scene (ground truth is not sent)."""
    from shared.wire.common import Frame

    return Frame(rgb=scene.rgb, depth=scene.depth, K=np.asarray(scene.K, np.float64),
                 T_world_camera=np.asarray(scene.T_world_camera, np.float64), mask=scene.mask,
                 stamp_ns=stamp_ns, camera=camera)


def frame_to_scene(frame: Frame) -> Scene:
    """A validated :class:`Scene` from a wire frame; raises :class:`SceneError` if it is bad."""
    return Scene(rgb=np.asarray(frame.rgb), depth=np.asarray(frame.depth), K=np.asarray(frame.K, np.float64),
                 T_world_camera=np.asarray(frame.T_world_camera, np.float64),
                 mask=None if frame.mask is None else np.asarray(frame.mask))
