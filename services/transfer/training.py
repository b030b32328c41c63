"""Self-supervised training of the transfer network (Cao & Bernard 2023, as used by AFT-Handover).

Per shape: the mesh (cotangent operators), its vertices as a point cloud (robust Laplacian) and a
few partial views (visible vertices from random viewpoints, their own cloud operators). Per
within-class pair (x, y): bidirectional regularised functional maps from the mesh features with the
bijectivity and orthogonality losses; a Sinkhorn point map from the full-cloud features coupled to
the (detached) functional map; cross-modal contrastive losses pulling each cloud / partial-view
point's feature to its own mesh vertex. The xyz input is augmented (rotation, anisotropic "skew"
scale, noise) independently on every forward pass. Part labels are used only for validation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import random
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from services.transfer.diffusion_net import INPUT_CHANNELS, DiffusionNet, ShapeTensors, input_features, save_weights
from services.transfer.fmaps import (
    bijectivity_loss,
    contrastive_loss,
    coupling_loss,
    nearest_neighbours,
    orthogonality_loss,
    regularised_fmap,
    sinkhorn,
)
from services.transfer.operators import Operators, compute_operators, unit_area_normalisation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (stored with the weights)."""

    name: str
    meshes_per_class: int
    n_vertices: int
    k_eig: int
    k_fm: int
    iterations: int
    batch_pairs: int
    lr: float
    input_type: str = "xyz"
    classes: tuple[str, ...] | None = None  # None: database.shapes.TRAIN_CLASSES
    width: int = 128
    n_blocks: int = 4
    out_channels: int = 128
    dropout: float = 0.5
    views_per_shape: int = 3
    val_meshes_per_class: int = 2
    rotation_deg: float = 20.0
    skew: float = 0.1
    noise: float = 0.01
    w_bij: float = 1.0
    w_orth: float = 1.0
    w_couple: float = 1e-3
    w_contrast: float = 10.0
    tau: float = 0.07
    sinkhorn_iters: int = 10
    sinkhorn_temperature: float = 0.2
    grad_clip: float = 1.0
    val_every: int = 250
    #: torch threads; 1 because on a shared 2-core machine two OpenMP threads ran 10x slower (spin-waits)
    threads: int = 1
    data_seed: int = 0


CONFIGS: dict[str, TrainConfig] = {
    # finishes on 2 contended CPU cores in well under an hour
    "small": TrainConfig(name="small", meshes_per_class=10, n_vertices=800, k_eig=64, k_fm=40,
                         iterations=1000, batch_pairs=1, lr=5e-4, dropout=0.1, views_per_shape=3, val_every=200),
    # the paper's scale (225 meshes, 200 eigenpairs, batch 32); for a GPU
    "paper": TrainConfig(name="paper", meshes_per_class=28, n_vertices=1500, k_eig=200, k_fm=80,
                         iterations=20000, batch_pairs=32, lr=1e-4, views_per_shape=6, val_every=1000),
    # seconds, for tests
    "tiny": TrainConfig(name="tiny", meshes_per_class=2, n_vertices=300, k_eig=24, k_fm=16, iterations=4,
                        batch_pairs=1, lr=1e-3, width=16, n_blocks=1, out_channels=16, views_per_shape=1,
                        val_meshes_per_class=1, val_every=2),
}


@dataclass
class LabelledShape:
    """A training or evaluation mesh: ``vertices`` (V, 3) float64, ``faces`` (F, 3), ``part_labels`` (V,)."""

    name: str
    object_class: str
    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    part_names: list[str]


@dataclass
class PreparedShape:
    """A normalised shape with its mesh, full-cloud and partial-view operators as tensors."""

    shape: LabelledShape
    vertices: np.ndarray
    mesh: ShapeTensors
    mesh_ops: Operators
    cloud: ShapeTensors
    views: list[tuple[np.ndarray, ShapeTensors, Operators]]


# --------------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------------


def simplify(shape: LabelledShape, n_vertices: int) -> LabelledShape:
    """Quadric decimation to about ``n_vertices`` (labels from the nearest original vertex); meshes
    already that small are only cleaned."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(shape.vertices),
                                     o3d.utility.Vector3iVector(shape.faces.astype(np.int32)))
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) > n_vertices * 1.15:
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=2 * n_vertices)
        mesh.remove_degenerate_triangles()
        mesh.remove_unreferenced_vertices()
    v = np.asarray(mesh.vertices, dtype=np.float64)
    _, idx = cKDTree(shape.vertices).query(v)
    return LabelledShape(shape.name, shape.object_class, v, np.asarray(mesh.triangles, dtype=np.int64),
                         shape.part_labels[idx], shape.part_names)


def visible_vertices(vertices: np.ndarray, rng: np.random.Generator, min_fraction: float = 0.25) -> np.ndarray:
    """Indices of the vertices seen from a random viewpoint (hidden-point removal)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vertices))
    radius = float(np.linalg.norm(vertices - vertices.mean(0), axis=1).max())
    for _ in range(10):
        d = rng.normal(size=3)
        cam = vertices.mean(0) + 3.0 * radius * d / np.linalg.norm(d)
        _, idx = pc.hidden_point_removal(cam, 300.0 * radius)
        idx = np.sort(np.asarray(idx, dtype=np.int64))
        if idx.size >= min_fraction * len(vertices):
            return idx
    return np.arange(len(vertices))


def generated_shape(object_class: str, seed: int, cache_dir: Path | None = None) -> LabelledShape:
    """``database.shapes.generate(object_class, seed)`` as a :class:`LabelledShape`, kept in
    ``cache_dir/shapes`` (the generator is deterministic and takes seconds per mesh)."""
    name = f"{object_class}_{seed}"
    path = None if cache_dir is None else Path(cache_dir) / "shapes" / f"{name}.npz"
    if path is not None and path.exists():
        with np.load(path) as z:
            return LabelledShape(name, object_class, z["vertices"], z["faces"], z["part_labels"],
                                 [str(n) for n in z["part_names"]])
    from database.shapes import generate

    m = generate(object_class, seed)
    shape = LabelledShape(name, object_class, np.asarray(m.vertices, dtype=np.float64),
                          np.asarray(m.faces, dtype=np.int64), np.asarray(m.part_labels, dtype=np.int64),
                          list(m.part_names))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, vertices=shape.vertices, faces=shape.faces, part_labels=shape.part_labels,
                 part_names=np.array(shape.part_names))
    return shape


def procedural_shapes(classes: Iterable[str], per_class: int, seed: int,
                      cache_dir: Path | None = None) -> list[LabelledShape]:
    """``per_class`` meshes of each class from the project's procedural generator."""
    return [generated_shape(cls, seed * 100_003 + i, cache_dir) for cls in classes for i in range(per_class)]


def prepare(shape: LabelledShape, config: TrainConfig, rng: np.random.Generator,
            cache_dir: Path | None) -> PreparedShape:
    """Simplify, normalise to unit area and compute every operator of one shape."""
    s = simplify(shape, config.n_vertices)
    centre, scale = unit_area_normalisation(s.vertices, s.faces)
    v = (s.vertices - centre) * scale
    s = dataclasses.replace(s, vertices=v)
    mesh_ops = compute_operators(v, s.faces, k_eig=config.k_eig, cache_dir=cache_dir)
    cloud_ops = compute_operators(v, None, k_eig=config.k_eig, cache_dir=cache_dir)
    views = []
    for _ in range(config.views_per_shape):
        idx = visible_vertices(v, rng)
        ops = compute_operators(v[idx], None, k_eig=config.k_eig, cache_dir=cache_dir)
        views.append((idx, ShapeTensors.from_operators([ops]), ops))
    return PreparedShape(s, v, ShapeTensors.from_operators([mesh_ops]), mesh_ops,
                         ShapeTensors.from_operators([cloud_ops]), views)


def dataset_hash(shapes: list[LabelledShape]) -> str:
    """SHA-1 over every vertex, face and label array of the training set."""
    h = hashlib.sha1()
    for s in shapes:
        for a in (s.vertices, s.faces, s.part_labels):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------------
# losses
# --------------------------------------------------------------------------------------------------


def augment(xyz: np.ndarray, config: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Random rotation (up to ``rotation_deg`` about a random axis), per-axis scale in 1 +- skew,
    Gaussian noise (clipped at 5 sigma)."""
    from shared.geometry import axis_angle

    axis = rng.normal(size=3)
    R = axis_angle(axis, np.radians(rng.uniform(-config.rotation_deg, config.rotation_deg)))
    scale = rng.uniform(1 - config.skew, 1 + config.skew, size=3)
    noise = np.clip(rng.normal(scale=config.noise, size=xyz.shape), -5 * config.noise, 5 * config.noise)
    return (xyz @ R.T) * scale + noise


class Trainer:
    """The model, its optimiser and the loss of one pair."""

    def __init__(self, config: TrainConfig, seed: int) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self.model = DiffusionNet(INPUT_CHANNELS[config.input_type], config.out_channels, config.width,
                                  config.n_blocks, config.dropout)
        self.optimiser = torch.optim.Adam(self.model.parameters(), lr=config.lr)

    def features(self, xyz: np.ndarray, ops: Operators, tensors: ShapeTensors, train: bool) -> torch.Tensor:
        if self.config.input_type == "xyz" and train:
            xyz = augment(xyz, self.config, self.rng)
        feats = torch.from_numpy(input_features(self.config.input_type, xyz, ops))
        return self.model(feats[None], tensors)[0]

    def pair_loss(self, x: PreparedShape, y: PreparedShape) -> dict[str, torch.Tensor]:
        c = self.config
        fm_x, fm_y = (self.features(s.vertices, s.mesh_ops, s.mesh, True) for s in (x, y))
        fc_x, fc_y = (self.features(s.vertices, s.mesh_ops, s.cloud, True) for s in (x, y))
        k = c.k_fm
        ev_x, ev_y = x.mesh.evals[:, :k], y.mesh.evals[:, :k]
        et_x, et_y = x.mesh.evecs_trans[:, :k], y.mesh.evecs_trans[:, :k]
        C_xy = regularised_fmap(fm_x[None], fm_y[None], ev_x, ev_y, et_x, et_y)
        C_yx = regularised_fmap(fm_y[None], fm_x[None], ev_y, ev_x, et_y, et_x)
        Pi_yx = sinkhorn((fc_y @ fc_x.T)[None], c.sinkhorn_iters, c.sinkhorn_temperature)
        losses = {
            "bij": c.w_bij * bijectivity_loss(C_xy, C_yx),
            "orth": c.w_orth * orthogonality_loss(C_xy, C_yx),
            "couple": c.w_couple * coupling_loss(C_xy, Pi_yx, x.mesh.evecs[:, :, :k], y.mesh.evecs[:, :, :k]),
        }
        contrast = torch.zeros(())
        for s, fm, fc in ((x, fm_x, fc_x), (y, fm_y, fc_y)):
            contrast = contrast + contrastive_loss(fm, fc, torch.arange(s.vertices.shape[0]), c.tau)
            idx, tensors, ops = s.views[int(self.rng.integers(len(s.views)))]
            fp = self.features(s.vertices[idx], ops, tensors, True)
            contrast = contrast + contrastive_loss(fm, fp, torch.from_numpy(idx), c.tau)
        losses["contrast"] = c.w_contrast * contrast
        return losses

    def step(self, pairs: list[tuple[PreparedShape, PreparedShape]]) -> dict[str, float]:
        self.model.train()
        self.optimiser.zero_grad()
        totals: dict[str, float] = {}
        loss = torch.zeros(())
        for x, y in pairs:
            parts = self.pair_loss(x, y)
            loss = loss + sum(parts.values()) / len(pairs)
            for name, value in parts.items():
                totals[name] = totals.get(name, 0.0) + value.item() / len(pairs)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimiser.step()
        totals["loss"] = loss.item()
        return totals

    @torch.no_grad()
    def validate(self, pairs: list[tuple[PreparedShape, PreparedShape]]) -> dict[str, float]:
        """Part-label transfer accuracy mesh x -> partial view of y (network and xyz NN)."""
        self.model.eval()
        net, xyz = [], []
        for x, y in pairs:
            idx, tensors, ops = y.views[0]
            fx = self.features(x.vertices, x.mesh_ops, x.mesh, False)
            fy = self.features(y.vertices[idx], ops, tensors, False)
            truth = y.shape.part_labels[idx]
            nn = nearest_neighbours(fy, fx)[:, 0].numpy()
            net.append(float((x.shape.part_labels[nn] == truth).mean()))
            nn_xyz = nearest_neighbours(torch.from_numpy(y.vertices[idx]), torch.from_numpy(x.vertices))[:, 0]
            xyz.append(float((x.shape.part_labels[nn_xyz.numpy()] == truth).mean()))
        return {"val_accuracy": float(np.mean(net)), "val_accuracy_xyz": float(np.mean(xyz))}

    def state(self, iteration: int, best: dict, history: list[dict]) -> dict:
        return {"iteration": iteration, "model": self.model.state_dict(), "optimiser": self.optimiser.state_dict(),
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "best": best,
                "history": history}

    def load_state(self, blob: dict) -> tuple[int, dict, list[dict]]:
        self.model.load_state_dict(blob["model"])
        self.optimiser.load_state_dict(blob["optimiser"])
        self.rng.bit_generator.state = blob["rng"]
        torch.set_rng_state(blob["torch_rng"])
        return int(blob["iteration"]), blob["best"], list(blob.get("history", []))


def arch_of(config: TrainConfig) -> dict:
    return {"in_channels": INPUT_CHANNELS[config.input_type], "out_channels": config.out_channels,
            "width": config.width, "n_blocks": config.n_blocks, "dropout": config.dropout,
            "input_type": config.input_type, "k_eig": config.k_eig}


def train(config: TrainConfig, out_dir: Path, *, seed: int = 0, resume: bool = False,
          checkpoint_dir: Path | None = None, shapes: list[LabelledShape] | None = None,
          cache_root: Path | None = None, progress: Callable[[int, int, dict[str, float]], None] | None = None) -> dict:
    """Train, checkpointing to ``checkpoint_dir/checkpoint.pt`` (default ``out_dir``) at every
    validation; write ``out_dir/transfer_<input>.pt`` (the best validation weights, small) and its
    metadata ``.json`` (config, data hash, metrics, timing). ``cache_root`` keeps generated shapes
    (``shapes/``) and operators (``operators/``). Returns the metadata."""
    torch.set_num_threads(config.threads)
    random.seed(seed)
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    source = "given"
    if shapes is None:
        from database.shapes import TRAIN_CLASSES

        source = f"database.shapes.generate (data_seed {config.data_seed})"

        classes = config.classes or tuple(TRAIN_CLASSES)
        shapes = procedural_shapes(classes, config.meshes_per_class + config.val_meshes_per_class, config.data_seed,
                                   cache_root)
    data_rng = np.random.default_rng(config.data_seed)
    log.info("preparing %d shapes", len(shapes))
    ops_cache = None if cache_root is None else cache_root / "operators"
    prepared = [prepare(s, config, data_rng, ops_cache) for s in shapes]
    prep_s = time.monotonic() - started
    by_class: dict[str, list[PreparedShape]] = {}
    for p in prepared:
        by_class.setdefault(p.shape.object_class, []).append(p)
    train_set = {c: ps[:-config.val_meshes_per_class] or ps for c, ps in by_class.items()}
    val_pairs = [(ps[0], ps[-1]) for ps in by_class.values() if len(ps) > 1]
    train_classes = [c for c, ps in train_set.items() if len(ps) > 1]
    if not train_classes:
        raise ValueError("every class needs at least two training meshes")

    trainer = Trainer(config, seed)
    start, best, history = 0, {"val_accuracy": -1.0}, []
    checkpoint_dir = checkpoint_dir or out_dir
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    ckpt = checkpoint_dir / "checkpoint.pt"
    if resume and ckpt.exists():
        start, best, history = trainer.load_state(torch.load(ckpt, weights_only=False))
        log.info("resumed at iteration %d", start)
    weights = out_dir / f"transfer_{config.input_type}.pt"
    for it in range(start, config.iterations):
        pairs = []
        for _ in range(config.batch_pairs):
            cls = train_classes[int(trainer.rng.integers(len(train_classes)))]
            i, j = trainer.rng.choice(len(train_set[cls]), 2, replace=False)
            pairs.append((train_set[cls][i], train_set[cls][j]))
        losses = trainer.step(pairs)
        if (it + 1) % config.val_every == 0 or it + 1 == config.iterations:
            losses.update(trainer.validate(val_pairs))
            history.append({"iteration": it + 1, **losses})
            if losses["val_accuracy"] > best["val_accuracy"]:
                best = {"iteration": it + 1, **losses}
                save_weights(weights, trainer.model, arch_of(config))
            torch.save(trainer.state(it + 1, best, history), ckpt)
        if progress is not None:
            progress(it + 1, config.iterations, losses)
    meta = {
        "model": weights.name, "config": dataclasses.asdict(config), "seed": seed,
        "data": {"source": source,
                 "hash": dataset_hash(shapes), "n_meshes": len(shapes),
                 "classes": sorted(by_class), "vertices_mean": float(np.mean([p.vertices.shape[0] for p in prepared]))},
        "metrics": {"best": best, "history": history},
        "timing": {"prepare_s": round(prep_s, 1), "total_s": round(time.monotonic() - started, 1),
                   "threads": config.threads, "resumed_from": start},
        "torch": torch.__version__,
    }
    (out_dir / f"transfer_{config.input_type}.json").write_text(json.dumps(meta, indent=1))
    return meta
