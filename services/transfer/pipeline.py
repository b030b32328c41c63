"""The transfer pipeline shared by the service, the evaluation and the benchmark.

Exemplar side (once): normalise the mesh (centre, unit area), its operators, its descriptors.
Query side (per request): canonical alignment into the exemplar's frame, the exemplar's
normalisation, point-cloud operators, descriptors, nearest neighbour in descriptor space (or in
xyz for the no-network baseline), labels copied back to every query point.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from services.transfer import pose_choice
from services.transfer.alignment import AlignmentResult, Similarity, align, part_centres
from services.transfer.diffusion_net import DiffusionNet, ShapeTensors, input_features, load_weights
from services.transfer.fmaps import nearest_neighbours
from services.transfer.nearest import NearestGrid, nearest_grid
from services.transfer.operators import (
    MIN_POINTS,
    DegenerateGeometry,
    Operators,
    compute_operators,
    content_hash,
    deduplicate,
    point_cloud_normals,
    unit_area_normalisation,
)

log = logging.getLogger(__name__)

#: Lookup methods: descriptor nearest neighbour, or xyz nearest neighbour after alignment (no network).
METHODS = ("diffusion_net", "xyz_nearest")
#: Queries larger than this are subsampled for the operators and the network; labels reach the rest
#: by xyz nearest neighbour (1,500: eigenpairs, Laplacian and network cost about half of 3,000).
MAX_QUERY_POINTS = 1500


#: Exemplar descriptors by (weights, input, mesh content hash, k).
_DESCRIPTORS: dict[tuple[str, str, str, int], torch.Tensor] = {}


@dataclass
class Exemplar:
    """A database object ready for transfer (arrays in the exemplar's own frame, metres).

    ``vertices`` (V, 3), ``faces`` (F, 3), ``part_labels`` (V,) int, ``heat`` (V,) float32 in [0, 1],
    ``area`` (V,) bool. ``centre``/``scale`` normalise to unit area; ``ops`` and ``descriptors``
    (V, C, unit length) belong to the normalised mesh; ``grid`` answers the alignment search's
    nearest vertices (own frame).
    """

    id: str
    object_class: str
    part_names: list[str]
    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    heat: np.ndarray
    area: np.ndarray
    centre: np.ndarray
    scale: float
    centres: dict[str, np.ndarray]
    ops: Operators | None = None
    descriptors: torch.Tensor | None = None
    tree: cKDTree | None = field(default=None, repr=False)
    grid: NearestGrid | None = field(default=None, repr=False)

    def normalise(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.centre) * self.scale


def whole_parts(exemplar: Exemplar, parts: list[str] | tuple[str, ...]) -> np.ndarray:
    """(V,) bool: the exemplar's vertices on any of ``parts``; ``KeyError`` for a part it lacks."""
    missing = [p for p in parts if p not in exemplar.part_names]
    if missing:
        raise KeyError(f"exemplar {exemplar.id} has no part {missing}")
    return np.isin(exemplar.part_labels, [exemplar.part_names.index(p) for p in parts])


@dataclass
class TransferResult:
    heat: np.ndarray
    area: np.ndarray
    alignment: AlignmentResult
    method: str
    timings_ms: dict[str, float]


class Transferer:
    """Holds the network and the exemplar descriptors; one instance per worker thread."""

    def __init__(self, weights: Path | None, device: str = "cpu", cache_dir: Path | None = None,
                 k_eig: int | None = None) -> None:
        self.device = torch.device(device)
        self.cache_dir = cache_dir
        self.model: DiffusionNet | None = None
        self.arch: dict = {}
        if weights is not None:
            self.model, self.arch = load_weights(weights, self.device)
        self.input_type: str = self.arch.get("input_type", "xyz")
        self.k_eig: int = k_eig or int(self.arch.get("k_eig", 128))
        self.model_name = Path(weights).stem if weights is not None else "none"
        self.exemplars: dict[str, Exemplar] = {}

    def randomise(self, seed: int) -> None:
        """Replace the trained weights by a random initialisation of the same architecture (the
        "untrained network" baseline); call before adding exemplars."""
        assert self.model is not None and not self.exemplars, "randomise a loaded model before adding exemplars"
        torch.manual_seed(seed)
        a = self.arch
        self.model = DiffusionNet(in_channels=a["in_channels"], out_channels=a["out_channels"], width=a["width"],
                                  n_blocks=a["n_blocks"], dropout=a.get("dropout", 0.5)).to(self.device).eval()
        self.model_name = f"untrained-seed{seed}"

    # ---- exemplars ------------------------------------------------------------------------------

    def add_exemplar(self, id: str, object_class: str, part_names: list[str], vertices: np.ndarray,
                     faces: np.ndarray, part_labels: np.ndarray, heat: np.ndarray, area: np.ndarray) -> Exemplar:
        """Normalise, compute operators, descriptors and the nearest-vertex grid, and keep the exemplar
        under ``id``."""
        v = np.asarray(vertices, dtype=np.float64)
        centre, scale = unit_area_normalisation(v, faces)
        ex = Exemplar(id=id, object_class=object_class, part_names=list(part_names), vertices=v,
                      faces=np.asarray(faces, dtype=np.int64), part_labels=np.asarray(part_labels),
                      heat=np.asarray(heat, dtype=np.float32), area=np.asarray(area, dtype=bool),
                      centre=centre, scale=scale, centres=part_centres(v, np.asarray(part_labels), list(part_names)))
        ex.tree = cKDTree(ex.normalise(v))
        ex.grid = nearest_grid(v, self.cache_dir)
        if self.model is not None:
            nv = ex.normalise(v)
            ex.ops = compute_operators(nv, ex.faces, k_eig=self.k_eig, cache_dir=self.cache_dir)
            weights = hashlib.sha1(b"".join(p.detach().cpu().numpy().tobytes() for p in self.model.parameters()))
            key = (weights.hexdigest(), self.input_type, content_hash(nv, ex.faces, None), ex.ops.k)
            if key not in _DESCRIPTORS:  # several services of one process (the evaluations) share them
                _DESCRIPTORS[key] = self._describe(nv, ex.ops)
            ex.descriptors = _DESCRIPTORS[key].to(self.device)
        self.exemplars[id] = ex
        return ex

    # ---- network --------------------------------------------------------------------------------

    @torch.no_grad()
    def _describe(self, vertices_normalised: np.ndarray, ops: Operators) -> torch.Tensor:
        assert self.model is not None
        feats = torch.from_numpy(input_features(self.input_type, vertices_normalised, ops)).to(self.device)
        out = self.model(feats, ShapeTensors.from_operators([ops], device=self.device))
        # unit length: the contrastive loss trains cosine similarity, so the nearest neighbour is cosine
        return torch.nn.functional.normalize(out, dim=-1)

    # ---- query ----------------------------------------------------------------------------------

    def align(self, points: np.ndarray, exemplar: Exemplar, pairs: list[tuple[str, str]],
              query_centres: dict[str, np.ndarray], up: np.ndarray | None = None) -> AlignmentResult:
        """Without part centres the pose must fit the objects' sizes (:func:`pose_choice.choose`)."""
        areas = pose_choice.vertex_areas(exemplar.vertices, exemplar.faces)

        def choose(candidates: list[AlignmentResult]) -> AlignmentResult:
            return pose_choice.choose(points, exemplar.vertices, areas, candidates)

        return align(points, exemplar.vertices, pairs=pairs, query_centres=query_centres,
                     exemplar_centres=exemplar.centres, up=up, choose=choose, grid=exemplar.grid)

    def transfer(self, points: np.ndarray, exemplar_id: str, *, pairs: list[tuple[str, str]] = (),  # type: ignore[assignment]
                 query_centres: dict[str, np.ndarray] | None = None, normals: np.ndarray | None = None,
                 camera_position: np.ndarray | None = None, method: str = "diffusion_net",
                 alignment: AlignmentResult | None = None, up: np.ndarray | None = None,
                 area_parts: list[str] | tuple[str, ...] = ()) -> TransferResult:
        """Heat (N,) and area (N,) for ``points`` (N, 3) world frame; raises ``KeyError`` for an unknown
        exemplar and :class:`~services.transfer.operators.DegenerateGeometry` for unusable clouds.

        ``up`` (3,): the table normal, for the upright alignment (see :func:`align`); ``alignment``
        overrides the canonical alignment (the evaluation's no-alignment baseline); ``area_parts``:
        exemplar parts whose whole extent is transferred as the area (heat 1), instead of the
        exemplar's contact patch."""
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; one of {METHODS}")
        if method == "diffusion_net" and self.model is None:
            raise ValueError("no network weights loaded")
        ex = self.exemplars[exemplar_id]
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        unique, inverse = deduplicate(points)
        if len(unique) < MIN_POINTS:
            raise DegenerateGeometry("CLOUD_TOO_SMALL", f"{len(unique)} distinct points, at least {MIN_POINTS} needed")
        if alignment is None:
            alignment = self.align(unique, ex, list(pairs), query_centres or {}, up)
        aligned = ex.normalise(alignment.transform.apply(unique))
        timings["alignment"] = (time.perf_counter() - t0) * 1000
        if method == "xyz_nearest":
            t1 = time.perf_counter()
            _, nn = ex.tree.query(aligned)  # type: ignore[union-attr]
            timings["lookup"] = (time.perf_counter() - t1) * 1000
        else:
            nn = self._network_lookup(aligned, unique, inverse, alignment.transform, normals, camera_position,
                                      ex, timings)
        timings["total"] = (time.perf_counter() - t0) * 1000
        heat, area = ex.heat, ex.area
        if area_parts:
            area = whole_parts(ex, area_parts)
            heat = area.astype(np.float32)
        return TransferResult(heat=heat[nn][inverse], area=area[nn][inverse], alignment=alignment,
                              method=method, timings_ms=timings)

    def _network_lookup(self, aligned: np.ndarray, unique: np.ndarray, inverse: np.ndarray, T: Similarity,
                        normals: np.ndarray | None, camera_position: np.ndarray | None, ex: Exemplar,
                        timings: dict[str, float]) -> np.ndarray:
        """Exemplar vertex index (U,) for each unique aligned point: nearest exemplar descriptor."""
        t0 = time.perf_counter()
        n_u = aligned.shape[0]
        subset = np.arange(n_u)
        if n_u > MAX_QUERY_POINTS:
            subset = np.sort(np.random.default_rng(0).choice(n_u, MAX_QUERY_POINTS, replace=False))
        pts = aligned[subset]
        if normals is not None:
            first = np.zeros(n_u, dtype=np.int64)
            first[inverse] = np.arange(inverse.shape[0])
            n = np.asarray(normals, dtype=np.float64)[first[subset]] @ T.rotation.T
        else:
            view = None if camera_position is None else ex.normalise(T.apply(np.asarray(camera_position)[None]))[0]
            n = point_cloud_normals(pts, viewpoint=view)
        ops = compute_operators(pts, None, k_eig=self.k_eig, normals=n)
        timings["operators"] = (time.perf_counter() - t0) * 1000
        t1 = time.perf_counter()
        feats = self._describe(pts, ops)
        timings["network"] = (time.perf_counter() - t1) * 1000
        t2 = time.perf_counter()
        nn_sub = nearest_neighbours(feats, ex.descriptors)[:, 0].cpu().numpy()  # type: ignore[arg-type]
        if subset.shape[0] < n_u:
            _, near = cKDTree(pts).query(aligned)
            nn = nn_sub[near]
        else:
            nn = nn_sub
        timings["lookup"] = (time.perf_counter() - t2) * 1000
        return nn
