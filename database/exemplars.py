"""The exemplar library: reference tools with named parts and the human-grasp affordance.

Each entry lives in ``<root>/<id>/``: ``exemplar.json`` (object, task, parts, human parts, how the
heat map was made, provenance, content hash) and ``mesh.npz`` (``vertices`` (V, 3) float64 metres,
``faces`` (F, 3) int32, ``part_labels`` (V,) int16, ``human_heat`` (V,) float32 in [0, 1],
``human_area`` (V,) bool). ``<root>/manifest.json`` lists the entries with their content hashes
and a hash of the whole library (a cache key for descriptors computed from it).

The human-grasp heat is ContactDB-like: a smooth bump, 1 at the grip centre (where the hand
closes on the human part), falling off as a Gaussian of the geodesic distance over the surface
(Euclidean where the mesh is not one closed manifold), and fading quickly outside the human parts.
``human_area = human_heat >= threshold``. Adding an entry needs no retraining: the transfer
service computes its descriptors from the mesh the first time it is asked.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

DEFAULT_ROOT = Path(__file__).resolve().parent / "exemplars"
FORMAT_VERSION = 1
_ID_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")


class ExemplarError(ValueError):
    """An exemplar that is invalid, missing or corrupt; the message says which and why."""


@dataclass(frozen=True)
class HeatSpec:
    """How the human-grasp heat is made. ``grip_fraction`` places the grip centre along the human
    parts' principal axis, from their far end (0) to where they meet the rest of the object (1);
    ``sigma_m`` is the Gaussian width over the surface (default: a third of the parts' length,
    clipped to 2-5 cm, about a hand's reach); ``spill_m`` how far heat reaches onto other parts."""

    grip_fraction: float = 0.5
    sigma_m: float | None = None
    spill_m: float = 0.008
    threshold: float = 0.5


@dataclass
class Exemplar:
    """One library entry. Arrays: ``vertices`` (V, 3) float64 m, ``faces`` (F, 3) int64,
    ``part_labels`` (V,) int64 into ``part_names``, ``human_heat`` (V,) float32 in [0, 1],
    ``human_area`` (V,) bool."""

    id: str
    object_class: str
    task: str
    part_names: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    human_heat: np.ndarray
    human_area: np.ndarray
    human_parts: list[str]
    content_hash: str = ""
    grip_centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    info: dict[str, Any] = field(default_factory=dict)

    def part_centres(self) -> dict[str, np.ndarray]:
        """Centroid (3,) of each part's vertices, by name (the anchors of canonical alignment)."""
        return {name: self.vertices[self.part_labels == k].mean(0) for k, name in enumerate(self.part_names)}

    @property
    def human_part_ids(self) -> list[int]:
        return [self.part_names.index(p) for p in self.human_parts]


# ---- the heat map --------------------------------------------------------------------------


def _surface_distance(vertices: np.ndarray, faces: np.ndarray, sources: np.ndarray) -> tuple[np.ndarray, str]:
    """(V,) distance from the ``sources`` vertex set: geodesic (heat method) on a closed manifold
    mesh, else Euclidean. Returns (distances, method name)."""
    from database.shapes import check_mesh

    check = check_mesh(vertices, faces)
    if check.closed_manifold:
        import potpourri3d as pp3d

        solver = pp3d.MeshHeatMethodDistanceSolver(vertices, faces)
        d = solver.compute_distance_multisource(list(map(int, sources)))
        if np.all(np.isfinite(d)):
            return np.maximum(d, 0.0), "geodesic"
    from scipy.spatial import cKDTree

    return cKDTree(vertices[sources]).query(vertices)[0], "euclidean"


def grip_centre_vertex(vertices: np.ndarray, part_labels: np.ndarray, human_ids: list[int],
                       grip_fraction: float) -> int:
    """The vertex of the human parts where the hand closes (see :class:`HeatSpec`)."""
    human = np.isin(part_labels, human_ids)
    pts = vertices[human]
    centre = pts.mean(0)
    axis = np.linalg.svd(pts - centre, full_matrices=False)[2][0]
    if (~human).any() and (vertices[~human].mean(0) - centre) @ axis < 0:
        axis = -axis  # from the far end toward the rest of the object
    s = (pts - centre) @ axis
    target = centre + axis * (s.min() + grip_fraction * (s.max() - s.min()))
    # the part's point nearest the target on its axis (for a ring-like handle: its inside)
    return int(np.nonzero(human)[0][np.argmin(np.linalg.norm(pts - target, axis=1))])


def human_heat_map(vertices: np.ndarray, faces: np.ndarray, part_labels: np.ndarray, human_ids: list[int],
                   spec: HeatSpec = HeatSpec()) -> tuple[np.ndarray, int, dict[str, Any]]:
    """(V,) float32 heat in [0, 1], the grip-centre vertex, and how it was made."""
    human = np.isin(part_labels, human_ids)
    centre = grip_centre_vertex(vertices, part_labels, human_ids, spec.grip_fraction)
    pts = vertices[human]
    length = float(np.ptp((pts - pts.mean(0)) @ np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][0]))
    sigma = spec.sigma_m if spec.sigma_m is not None else float(np.clip(length / 3, 0.02, 0.05))
    d_centre, method = _surface_distance(vertices, faces, np.array([centre]))
    heat = np.exp(-0.5 * (d_centre / sigma) ** 2)
    if (~human).any():
        d_part, _ = _surface_distance(vertices, faces, np.nonzero(human)[0])
        heat = np.where(human, heat, heat * np.exp(-0.5 * (d_part / spec.spill_m) ** 2))
    heat = (heat / heat.max()).astype(np.float32)
    return heat, centre, {"method": method, "sigma_m": sigma, "grip_fraction": spec.grip_fraction,
                          "spill_m": spec.spill_m, "threshold": spec.threshold}


# ---- validation and hashing -----------------------------------------------------------------


def validate_entry(entry_id: str, object_class: str, task: str, vertices: np.ndarray, faces: np.ndarray,
                   part_labels: np.ndarray, part_names: tuple[str, ...], human_parts: list[str]) -> None:
    """Raise :class:`ExemplarError` naming the first problem."""
    if not _ID_RE.match(entry_id):
        raise ExemplarError(f"id {entry_id!r} must be lower-case letters, digits, '-' or '_' (max 64)")
    if not object_class.strip() or not task.strip():
        raise ExemplarError("object class and task must not be empty")
    v, f, lab = np.asarray(vertices), np.asarray(faces), np.asarray(part_labels)
    if v.ndim != 2 or v.shape[1] != 3 or v.dtype.kind != "f":
        raise ExemplarError(f"vertices must be a float (V, 3) array, got {v.dtype} {v.shape}")
    if not 100 <= len(v) <= 50_000:
        raise ExemplarError(f"the mesh needs 100 to 50,000 vertices, has {len(v)}")
    if not np.all(np.isfinite(v)):
        raise ExemplarError("vertices contain NaN or infinite values")
    extent = float(np.ptp(v, axis=0).max())
    if not 0.02 <= extent <= 2.0:
        hint = " (millimetres? the library uses metres)" if extent > 2.0 else ""
        raise ExemplarError(f"the mesh is {extent:.3g} m across; expected a hand-held tool of 0.02-2 m{hint}")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu" or len(f) == 0:
        raise ExemplarError(f"faces must be a non-empty integer (F, 3) array, got {f.dtype} {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ExemplarError(f"faces index vertices out of range [0, {len(v)})")
    if lab.shape != (len(v),) or lab.dtype.kind not in "iu":
        raise ExemplarError(f"part labels must be one integer per vertex ({len(v)},), got {lab.dtype} {lab.shape}")
    if len(part_names) < 1 or len(set(part_names)) != len(part_names):
        raise ExemplarError(f"part names must be distinct and at least one, got {list(part_names)}")
    if lab.min() < 0 or lab.max() >= len(part_names):
        raise ExemplarError(f"part labels must lie in [0, {len(part_names)}) for parts {list(part_names)}")
    empty = [p for k, p in enumerate(part_names) if not np.any(lab == k)]
    if empty:
        raise ExemplarError(f"part(s) {empty} have no vertex")
    unknown = [p for p in human_parts if p not in part_names]
    if not human_parts or unknown:
        raise ExemplarError(f"human parts {human_parts} must be a non-empty subset of {list(part_names)}")
    if len(human_parts) == len(part_names):
        raise ExemplarError("every part is a human part: the robot would have nothing left to hold")


def content_hash(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the entry's metadata (sorted JSON, no hash field) and its arrays' bytes."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in meta.items() if k != "content_hash"}, sort_keys=True).encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ---- reading --------------------------------------------------------------------------------


def _root(root: Path | str | None) -> Path:
    if root is not None:
        return Path(root)
    env = os.environ.get("AFT_EXEMPLAR_DIR")
    return Path(env) if env else DEFAULT_ROOT


def _read_entry(folder: Path) -> Exemplar:
    try:
        meta = json.loads((folder / "exemplar.json").read_text())
        with np.load(folder / "mesh.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise ExemplarError(f"exemplar {folder.name}: missing file {Path(exc.filename).name}") from exc
    except (ValueError, OSError) as exc:
        raise ExemplarError(f"exemplar {folder.name}: unreadable ({exc})") from exc
    expected = meta.get("content_hash", "")
    actual = content_hash(meta, arrays)
    if expected != actual:
        raise ExemplarError(f"exemplar {folder.name}: content hash mismatch (files changed since written)")
    return Exemplar(
        id=meta["id"], object_class=meta["object_class"], task=meta["task"], part_names=tuple(meta["part_names"]),
        vertices=arrays["vertices"].astype(np.float64), faces=arrays["faces"].astype(np.int64),
        part_labels=arrays["part_labels"].astype(np.int64), human_heat=arrays["human_heat"].astype(np.float32),
        human_area=arrays["human_area"].astype(bool), human_parts=list(meta["human_parts"]),
        content_hash=actual, grip_centre=np.asarray(meta["grip_centre_m"], np.float64),
        info={k: meta[k] for k in ("heat", "source") if k in meta})


def read_manifest(root: Path | str | None = None) -> dict[str, Any]:
    """The library manifest: ``{"format_version", "library_hash", "entries": [{id, object_class,
    task, human_parts, content_hash}]}``."""
    path = _root(root) / "manifest.json"
    if not path.is_file():
        raise ExemplarError(f"no exemplar library at {path.parent} (manifest.json missing)")
    return json.loads(path.read_text())


def library_stamp(root: Path | str | None = None) -> tuple[int, int, int] | None:
    """``(inode, mtime_ns, size)`` of the library's manifest, ``None`` where there is none: it changes
    whenever an entry is added or replaced (the manifest is written after the entry, then renamed
    into place), so a reader can keep what it read until the stamp moves. One ``stat``, no reading."""
    try:
        st = (_root(root) / "manifest.json").stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def load_library(root: Path | str | None = None) -> list[Exemplar]:
    """Every entry of the library at ``root`` (default: the bundled ``database/exemplars``, or
    ``AFT_EXEMPLAR_DIR``), checked against the manifest's content hashes."""
    base = _root(root)
    out = []
    for item in read_manifest(base)["entries"]:
        ex = _read_entry(base / item["id"])
        if ex.content_hash != item["content_hash"]:
            raise ExemplarError(f"exemplar {item['id']}: content hash differs from the manifest's")
        out.append(ex)
    return out


def get_exemplar(entry_id: str, root: Path | str | None = None) -> Exemplar:
    """One entry by id; :class:`ExemplarError` if it is not in the library."""
    ids = [e["id"] for e in read_manifest(root)["entries"]]
    if entry_id not in ids:
        raise ExemplarError(f"no exemplar {entry_id!r}; the library has {', '.join(ids) or 'none'}")
    return _read_entry(_root(root) / entry_id)


# ---- writing --------------------------------------------------------------------------------


def _write_manifest(base: Path) -> dict[str, Any]:
    entries = []
    for folder in sorted(p for p in base.iterdir() if (p / "exemplar.json").is_file()):
        meta = json.loads((folder / "exemplar.json").read_text())
        entries.append({k: meta[k] for k in ("id", "object_class", "task", "human_parts", "content_hash")})
    library_hash = hashlib.sha256("".join(e["content_hash"] for e in entries).encode()).hexdigest()
    manifest = {"format_version": FORMAT_VERSION, "library_hash": library_hash, "entries": entries}
    tmp = base / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    tmp.replace(base / "manifest.json")
    return manifest


def add_exemplar(entry_id: str, object_class: str, task: str, vertices: np.ndarray, faces: np.ndarray,
                 part_labels: np.ndarray, part_names: tuple[str, ...] | list[str], human_parts: list[str],
                 root: Path | str | None = None, heat: HeatSpec = HeatSpec(),
                 human_heat: np.ndarray | None = None, source: dict[str, Any] | None = None,
                 overwrite: bool = False) -> Exemplar:
    """Validate and write a new entry, then update the manifest; returns it as loaded back.

    ``human_heat`` (V,) in [0, 1] may be given (a measured contact map); otherwise it is made from
    ``heat``. Raises :class:`ExemplarError` on invalid input or an existing id (unless
    ``overwrite``)."""
    part_names = tuple(part_names)
    validate_entry(entry_id, object_class, task, vertices, faces, part_labels, part_names, list(human_parts))
    base = _root(root)
    base.mkdir(parents=True, exist_ok=True)
    folder = base / entry_id
    if folder.exists() and not overwrite:
        raise ExemplarError(f"exemplar {entry_id!r} already exists in {base} (choose another id or overwrite)")
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    lab = np.asarray(part_labels, np.int64)
    human_ids = [part_names.index(p) for p in human_parts]
    if human_heat is None:
        heat_map, centre, heat_info = human_heat_map(v, f, lab, human_ids, heat)
    else:
        heat_map = np.asarray(human_heat, np.float32)
        if heat_map.shape != (len(v),) or not np.all(np.isfinite(heat_map)) or heat_map.min() < 0 or heat_map.max() > 1:
            raise ExemplarError(f"human_heat must be ({len(v)},) values in [0, 1]")
        centre = int(np.argmax(heat_map))
        heat_info = {"method": "given", "threshold": heat.threshold}
    area = heat_map >= heat.threshold
    if not area.any():
        raise ExemplarError(f"no vertex reaches the heat threshold {heat.threshold}")
    arrays = {"vertices": v, "faces": f.astype(np.int32), "part_labels": lab.astype(np.int16),
              "human_heat": heat_map, "human_area": area}
    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION, "id": entry_id, "object_class": object_class, "task": task,
        "part_names": list(part_names), "human_parts": list(human_parts),
        "grip_centre_m": v[centre].tolist(), "heat": heat_info, "source": source or {},
        "n_vertices": len(v), "n_faces": len(f),
        "part_vertex_counts": {p: int(np.sum(lab == k)) for k, p in enumerate(part_names)},
        "human_area_fraction": float(area.mean()),
    }
    meta["content_hash"] = content_hash(meta, arrays)
    staging = Path(tempfile.mkdtemp(prefix=f".{entry_id}-", dir=base))
    try:
        np.savez_compressed(staging / "mesh.npz", **arrays)
        (staging / "exemplar.json").write_text(json.dumps(meta, indent=1) + "\n")
        if folder.exists():
            shutil.rmtree(folder)
        staging.replace(folder)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    _write_manifest(base)
    log.info("added exemplar %s (%s, %s) to %s", entry_id, object_class, task, base)
    return _read_entry(folder)


#: The paper's compact library: (id, class, task, human parts, generator seed, heat spec).
DEFAULT_ENTRIES: tuple[tuple[str, str, str, tuple[str, ...], int, HeatSpec], ...] = (
    ("mug-drink", "mug", "drink", ("handle",), 3, HeatSpec(grip_fraction=0.5)),
    ("hammer-hammer", "hammer", "hammer", ("handle",), 1, HeatSpec(grip_fraction=0.3)),
    ("pan-cook", "pan", "cook", ("handle",), 2, HeatSpec(grip_fraction=0.45)),
    ("bottle-drink", "bottle", "drink", ("body",), 4, HeatSpec(grip_fraction=0.55)),
    # one entry per further generator class, so that a class left out still leaves similar shapes
    ("knife-cut", "knife", "cut", ("handle",), 5, HeatSpec()),
    ("screwdriver-screw", "screwdriver", "screw", ("handle",), 5, HeatSpec()),
    ("scissors-cut", "scissors", "cut", ("handles",), 5, HeatSpec()),
    ("spoon-stir", "spoon", "stir", ("handle",), 5, HeatSpec()),
    ("flashlight-illuminate", "flashlight", "illuminate", ("body",), 5, HeatSpec()),
    ("spatula-flip", "spatula", "flip", ("handle",), 5, HeatSpec()),
    ("wrench-tighten", "wrench", "tighten", ("handle",), 5, HeatSpec()),
    ("fork-eat", "fork", "eat", ("handle",), 5, HeatSpec()),
    ("ladle-serve", "ladle", "serve", ("handle",), 5, HeatSpec()),
    ("toothbrush-brush", "toothbrush", "brush teeth", ("handle",), 5, HeatSpec()),
)


def built_from(exemplar: Exemplar) -> str:
    """The object class an entry was built from (its ``source.object_class``, else its own class)."""
    return str(exemplar.info.get("source", {}).get("object_class") or exemplar.object_class)


def without_classes(exemplars: list[Exemplar], classes: list[str] | tuple[str, ...]) -> list[Exemplar]:
    """The entries neither of nor built from any of ``classes`` (leave-one-class-out)."""
    drop = {c.strip().lower() for c in classes}
    return [e for e in exemplars if e.object_class.lower() not in drop and built_from(e).lower() not in drop]


def build_default_library(root: Path | str | None = None) -> list[Exemplar]:
    """(Re)write the default entries from the procedural generator (fixed seeds)."""
    from database.shapes import GENERATOR_VERSION, generate

    out = []
    for entry_id, cls, task, human, seed, spec in DEFAULT_ENTRIES:
        m = generate(cls, seed)
        out.append(add_exemplar(entry_id, cls, task, m.vertices, m.faces, m.part_labels, m.part_names,
                                list(human), root=root, heat=spec, overwrite=True,
                                source={"generator": "database.shapes", "generator_version": GENERATOR_VERSION,
                                        "object_class": cls, "seed": seed}))
    return out
