"""Readers for the real evaluation data in ``../shared/data`` (found by
``shared.settings.default_data_dir()``, or ``AFT_DATA_DIR``): part-labelled YCB / ContactDB meshes,
UMD_i RGB-D crops with affordance labels, and real RealSense frames. Nothing is copied.

Layout and conventions are those of ``<data>/README.md``: meshes in metres centred at their
bounding-box centre, one part label per vertex, ``human_grasp_part`` the part a person holds to
use the object; UMD depth in millimetres (converted to metres here), grasp = label channel 0 == 1.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from database.shapes.mesh import read_mesh
from shared.settings import default_data_dir

#: UMD affordance channels of ``label_rank``, in order.
UMD_AFFORDANCES: tuple[str, ...] = ("grasp", "cut", "scoop", "contain", "pound", "support", "wrap-grasp")
_UMD_STEM = re.compile(r"^UMD_i/dataset/(?P<instance>(?P<cls>[a-z]+)_\d+)/(?P<stem>[a-z]+_\d+_\d+)_rgb\.jpg$")


class DataError(FileNotFoundError):
    """The real data folder or one of its files is missing or malformed."""


def data_root(root: Path | str | None = None) -> Path:
    """The data folder (``root``, else ``default_data_dir()``); :class:`DataError` if absent."""
    path = Path(root) if root is not None else default_data_dir()
    if not (path / "manifest.json").is_file():
        raise DataError(f"real data not found at {path} (no manifest.json; set AFT_DATA_DIR)")
    return path


def manifest(root: Path | str | None = None) -> dict[str, Any]:
    return json.loads((data_root(root) / "manifest.json").read_text())


@dataclass
class RealObject:
    """A real scanned mesh with part labels: ``vertices`` (V, 3) float64 m, ``faces`` (F, 3) int64,
    ``part_labels`` (V,) int64 into ``part_names``."""

    id: str
    object_class: str
    part_names: tuple[str, ...]
    human_grasp_part: str
    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def human_part_id(self) -> int:
        return self.part_names.index(self.human_grasp_part)


def object_ids(root: Path | str | None = None, object_class: str | None = None) -> list[str]:
    """Ids of the real meshes (of one class if given), in manifest order."""
    return [o["id"] for o in manifest(root)["objects"] if object_class in (None, o["class"])]


def load_object(object_id: str, root: Path | str | None = None) -> RealObject:
    """One real mesh with its labels; :class:`DataError` if unknown or inconsistent."""
    base = data_root(root)
    entries = {o["id"]: o for o in manifest(base)["objects"]}
    if object_id not in entries:
        raise DataError(f"no real object {object_id!r}; known: {', '.join(entries)}")
    meta = entries[object_id]
    try:
        v, f = read_mesh(base / meta["mesh"])
    except ValueError as exc:
        raise DataError(str(exc)) from exc
    labels = np.load(base / meta["labels"]).astype(np.int64)
    if labels.shape != (len(v),):
        raise DataError(f"{object_id}: {labels.shape[0]} labels for {len(v)} vertices")
    parts = tuple(meta["parts"][str(k)] for k in range(len(meta["parts"])))
    info = {k: meta[k] for k in ("source", "license", "pca_axes", "label_method") if k in meta}
    return RealObject(object_id, meta["class"], parts, meta["human_grasp_part"], v, f, labels, info)


@dataclass
class UmdSample:
    """One UMD_i crop: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres (0 = no reading),
    ``mask`` (H, W) bool, ``label_rank`` (H, W, 7) uint8 (0 background, 9 not this affordance,
    1-3 rank). No intrinsics come with the crops."""

    stem: str
    object_class: str
    instance: str
    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    label_rank: np.ndarray

    @property
    def grasp(self) -> np.ndarray:
        """(H, W) bool: the primary grasp region."""
        return self.label_rank[..., 0] == 1


def _umd_zip(root: Path | str | None) -> zipfile.ZipFile:
    path = data_root(root) / "umd_i" / "UMD_i.zip"
    if not path.is_file():
        raise DataError(f"UMD_i archive not found at {path}")
    return zipfile.ZipFile(path)


def umd_samples(root: Path | str | None = None, object_class: str | None = None) -> list[str]:
    """Stems of the UMD_i samples (``<class>_<nn>_<frame>``), of one class if given."""
    with _umd_zip(root) as z:
        found = [m for m in map(_UMD_STEM.match, z.namelist()) if m]
    return sorted(m["stem"] for m in found if object_class in (None, m["cls"]))


def load_umd(stem: str, root: Path | str | None = None) -> UmdSample:
    """One UMD_i sample read from the archive."""
    from PIL import Image

    m = re.match(r"^(?P<instance>(?P<cls>[a-z]+)_\d+)_\d+$", stem)
    if not m:
        raise DataError(f"bad UMD_i sample name {stem!r} (expected <class>_<nn>_<frame>)")
    prefix = f"UMD_i/dataset/{m['instance']}/{stem}"
    with _umd_zip(root) as z:
        try:
            rgb = np.asarray(Image.open(io.BytesIO(z.read(prefix + "_rgb.jpg"))).convert("RGB"))
            depth_mm = np.asarray(Image.open(io.BytesIO(z.read(prefix + "_depth.png"))))
            mask = np.asarray(Image.open(io.BytesIO(z.read(prefix + "_mask.jpg"))).convert("RGB")).max(-1) > 127
            label = np.load(io.BytesIO(z.read(prefix + "_label_rank.npy")))
        except KeyError as exc:
            raise DataError(f"UMD_i sample {stem!r} not in the archive") from exc
    return UmdSample(stem, m["cls"], m["instance"], rgb, (depth_mm.astype(np.float32) / 1000.0), mask,
                     label.astype(np.uint8))


def iter_umd(root: Path | str | None = None, object_class: str | None = None) -> Iterator[UmdSample]:
    for stem in umd_samples(root, object_class):
        yield load_umd(stem, root)


def real_frames(root: Path | str | None = None) -> list[Path]:
    """The real RGB-D frames (scene files, see ``shared.scene``)."""
    return sorted((data_root(root) / "real_frames").glob("*.npz"))
