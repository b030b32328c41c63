"""``aft-handover eval transfer``: the paper's Tables 1-3 on our data.

Partial clouds are ray-cast from meshes (one simulated depth camera at a random viewpoint); each
point's ground truth is whether the vertex nearest its hit lies in the object's human-grasp part.
Exemplars carry the same part-based label, so the score measures the transfer alone. Conditions:

* ``canonical``: the query stays in its canonical frame (the paper's "aligned dataset"; procedural
  shapes only, whose classes share one frame convention);
* ``aligned``: the query gets a random pose (rotation, translation) and our part-centre alignment
  brings it back (rough centres: visible part means plus noise);
* ``no_centres``: random pose, aligned without part centres (PCA axes, both signs, roll searched by
  chamfer): what an object chosen by shape gets;
* ``rotated``: random pose, only centre and scale matched (no alignment; the paper's rotated set).

Methods: ``diffusion_net`` (descriptor nearest neighbour; one row per trained input feature, and
one for a randomly initialised network of the first one's architecture, "untrained") and
``xyz_nearest`` (nearest exemplar vertex in xyz, no network). Datasets: procedural test shapes
(seeds disjoint from training) and the real scans of ``../shared/data`` when present.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.transfer.alignment import AlignmentResult, Similarity, part_centres
from services.transfer.partial_views import render_partial
from services.transfer.pipeline import Transferer
from services.transfer.training import LabelledShape, generated_shape
from shared.geometry import axis_angle

log = logging.getLogger(__name__)

#: (source exemplar class, target query class) pairs of Table 3 (the paper's three first).
CROSS_CLASS: tuple[tuple[str, str], ...] = (
    ("hammer", "screwdriver"), ("mug", "knife"), ("pan", "scissors"), ("hammer", "knife"),
    ("pan", "mug"), ("mug", "pan"), ("hammer", "spoon"), ("pan", "knife"),
)
HANDLE_NAMES = ("handle", "handles")
#: Seeds of the procedural test shapes and exemplars (training uses 0 .. 99).
TEST_SEED, EXEMPLAR_SEED = 50_000, 90_000


@dataclass(frozen=True)
class EvalSettings:
    shapes_per_class: int = 2
    views_per_shape: int = 3
    n_points: int = 2000
    classes: tuple[str, ...] | None = None  # None: every generator class
    real: bool = True
    cross: bool = True
    centre_noise: float = 0.02  # part-centre noise, fraction of the object's extent
    seed: int = 0


#: Seconds, for tests: two classes, one view each, one cross-class pair, no real scans.
QUICK = EvalSettings(shapes_per_class=1, views_per_shape=1, n_points=600, classes=("hammer", "screwdriver"),
                     real=False, cross=True)


@dataclass
class Case:
    """One query shape against one exemplar."""

    dataset: str
    query: LabelledShape
    exemplar: LabelledShape
    query_human: str
    exemplar_human: str
    seen: bool
    canonical: bool
    pairs: list[tuple[str, str]] = field(default_factory=list)

    @property
    def kind(self) -> str:
        return "matched" if self.query.object_class == self.exemplar.object_class else "cross"


def human_part(part_names: list[str]) -> str:
    """The part a person holds: the handle where there is one, else the body."""
    for name in (*HANDLE_NAMES, "body"):
        if name in part_names:
            return name
    return part_names[0]


def part_mapping(query_parts: list[str], exemplar_parts: list[str]) -> list[tuple[str, str]]:
    """(query part, exemplar part): same names, handle <-> handles, then the one remaining part each."""
    pairs = [(p, p) for p in query_parts if p in exemplar_parts]
    qh = [p for p in query_parts if p in HANDLE_NAMES and p not in dict(pairs)]
    eh = [p for p in exemplar_parts if p in HANDLE_NAMES and p not in dict(pairs).values()]
    if qh and eh:
        pairs.append((qh[0], eh[0]))
    q_rest = [p for p in query_parts if p not in dict(pairs)]
    e_rest = [p for p in exemplar_parts if p not in dict(pairs).values()]
    if len(q_rest) == 1 and len(e_rest) == 1:
        pairs.append((q_rest[0], e_rest[0]))
    return pairs


def random_pose(rng: np.random.Generator) -> Similarity:
    axis = rng.normal(size=3)
    return Similarity(axis_angle(axis, rng.uniform(0, 2 * np.pi)), rng.normal(scale=0.3, size=3), 1.0)


def centre_scale_only(query: np.ndarray, exemplar: np.ndarray) -> Similarity:
    """The no-alignment baseline: centroids matched, RMS radius matched, no rotation."""
    cq, ce = query.mean(0), exemplar.mean(0)
    s = float(np.sqrt(((exemplar - ce) ** 2).sum(1).mean() / max(((query - cq) ** 2).sum(1).mean(), 1e-12)))
    return Similarity(np.eye(3), ce - s * cq, s)


# --------------------------------------------------------------------------------------------------
# cases
# --------------------------------------------------------------------------------------------------


def procedural_cases(settings: EvalSettings, cache_root: Path | None = None) -> Iterator[Case]:
    from database.shapes import CLASSES, TRAIN_CLASSES

    classes = settings.classes or CLASSES
    exemplars = {c: generated_shape(c, EXEMPLAR_SEED, cache_root) for c in
                 {*classes, *(s for s, t in CROSS_CLASS if settings.cross and t in classes)}}
    for cls in classes:
        for i in range(settings.shapes_per_class):
            q = generated_shape(cls, TEST_SEED + i, cache_root)
            sources = [cls] + [s for s, t in CROSS_CLASS if settings.cross and t == cls]
            for src in sources:
                ex = exemplars[src]
                yield Case("procedural", q, ex, human_part(q.part_names), human_part(ex.part_names),
                           cls in TRAIN_CLASSES, True, part_mapping(q.part_names, ex.part_names))


def real_shapes(data_dir: Path) -> list[tuple[LabelledShape, str]]:
    """The scans of the manifest with their human-grasp part."""
    import open3d as o3d

    manifest = json.loads((data_dir / "manifest.json").read_text())
    out = []
    for o in manifest["objects"]:
        if len(o["parts"]) < 2:
            continue  # a one-part object makes a trivial (all-positive) score
        mesh = o3d.io.read_triangle_mesh(str(data_dir / o["mesh"]))
        names = [o["parts"][str(i)] for i in range(len(o["parts"]))]
        out.append((LabelledShape(o["id"], o["class"], np.asarray(mesh.vertices, dtype=np.float64),
                                  np.asarray(mesh.triangles, dtype=np.int64),
                                  np.load(data_dir / o["labels"]).astype(np.int64), names), o["human_grasp_part"]))
    return out


def real_cases(data_dir: Path, settings: EvalSettings) -> Iterator[Case]:
    """Every ordered pair of different scans of one class, and the cross-class pairs."""
    from database.shapes import TRAIN_CLASSES

    shapes = real_shapes(data_dir)
    for q, qh in shapes:
        for ex, eh in shapes:
            if q.name == ex.name:
                continue
            matched = q.object_class == ex.object_class
            cross = settings.cross and (ex.object_class, q.object_class) in CROSS_CLASS
            if matched or cross:
                yield Case("real", q, ex, qh, eh, q.object_class in TRAIN_CLASSES, False,
                           part_mapping(q.part_names, ex.part_names))


# --------------------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------------------


def scores(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Accuracy (%) of the binary human area and the confusion counts of one cloud."""
    return {"accuracy": 100.0 * float((pred == truth).mean()), "tp": int((pred & truth).sum()),
            "fp": int((pred & ~truth).sum()), "fn": int((~pred & truth).sum())}


def metrics(rows: list[dict]) -> dict[str, float]:
    """Mean per-cloud accuracy; precision and recall (%) pooled over the clouds (a view that misses
    the human part has no recall of its own)."""
    if not rows:
        return {"accuracy": float("nan"), "precision": float("nan"), "recall": float("nan")}
    tp, fp, fn = (sum(r[k] for r in rows) for k in ("tp", "fp", "fn"))
    return {"accuracy": float(np.mean([r["accuracy"] for r in rows])),
            "precision": 100.0 * tp / (tp + fp) if tp + fp else float("nan"),
            "recall": 100.0 * tp / (tp + fn) if tp + fn else float("nan")}


def _exemplar_key(t: Transferer, ex: LabelledShape, human: str) -> str:
    if ex.name not in t.exemplars:
        area = ex.part_labels == ex.part_names.index(human)
        t.add_exemplar(ex.name, ex.object_class, ex.part_names, ex.vertices, ex.faces, ex.part_labels,
                       area.astype(np.float32), area)
    return ex.name


def run_case(case: Case, transferers: dict[str, Transferer], settings: EvalSettings,
             rng: np.random.Generator) -> list[dict]:
    """Every view x condition x method of one case."""
    records = []
    truth_part = case.query.part_names.index(case.query_human)
    extent = float(np.linalg.norm(case.query.vertices.max(0) - case.query.vertices.min(0)))
    # canonical frames are shared within a class (elongated tools also share one across classes, mugs
    # and bottles stand upright), so the canonical condition is only meaningful class-matched
    conditions = ["aligned", "no_centres", "rotated"] + (["canonical"] if case.canonical and case.kind == "matched"
                                                         else [])
    for view in range(settings.views_per_shape):
        points, nearest, eye = render_partial(case.query, rng, settings.n_points)
        labels = case.query.part_labels[nearest]
        truth = labels == truth_part
        pose = random_pose(rng)
        world = pose.apply(points)
        camera = pose.apply(eye[None])[0]
        centres = {k: c + rng.normal(scale=settings.centre_noise * extent, size=3)
                   for k, c in part_centres(world, labels, case.query.part_names).items()}
        keys = {f: _exemplar_key(t, case.exemplar, case.exemplar_human) for f, t in transferers.items()}
        base = next(iter(transferers.values()))
        ex_vertices = base.exemplars[keys[next(iter(transferers))]].vertices
        for condition in conditions:
            if condition == "canonical":
                alignment = _canonical(points, ex_vertices, pose)
            elif condition == "rotated":
                alignment = AlignmentResult(centre_scale_only(world, ex_vertices), "none", 0.0, 0.0, [])
            elif condition == "no_centres":
                alignment = base.align(world, base.exemplars[keys[next(iter(transferers))]], [], {})
            else:
                alignment = base.align(world, base.exemplars[keys[next(iter(transferers))]], case.pairs, centres)
            for feature, t in transferers.items():
                method = "diffusion_net" if t.model is not None else "xyz_nearest"
                res = t.transfer(world, keys[feature], camera_position=camera, method=method, alignment=alignment)
                records.append({
                    "dataset": case.dataset, "query": case.query.name, "query_class": case.query.object_class,
                    "exemplar": case.exemplar.name, "exemplar_class": case.exemplar.object_class,
                    "kind": case.kind, "seen": case.seen, "view": view, "condition": condition,
                    "method": method, "feature": feature, "n_points": len(points),
                    **scores(res.area, truth), "ms": res.timings_ms.get("total", 0.0)})
    return records


def _canonical(points: np.ndarray, exemplar: np.ndarray, pose: Similarity) -> AlignmentResult:
    """Undo the random pose (``points`` are the canonical-frame view), then match the bounding-box
    centres and the largest extents: ``x_e = s R^T (x - t) - s c_q + c_e``."""
    s = float(np.ptp(exemplar, axis=0).max() / max(float(np.ptp(points, axis=0).max()), 1e-9))
    centre_q = 0.5 * (points.min(0) + points.max(0))
    centre_e = 0.5 * (exemplar.min(0) + exemplar.max(0))
    Rt = pose.rotation.T
    return AlignmentResult(Similarity(Rt, -s * Rt @ pose.translation - s * centre_q + centre_e, s), "canonical",
                           0.0, 0.0, [])


# --------------------------------------------------------------------------------------------------
# tables
# --------------------------------------------------------------------------------------------------


def _mean(rows: list[dict], key: str) -> float:
    return float(np.mean([r[key] for r in rows])) if rows else float("nan")


def _class_mean(per_class: dict[str, dict[str, float]], seen: dict[str, bool], want: bool) -> float:
    values = [v["accuracy"] for c, v in per_class.items() if seen[c] == want]
    return float(np.mean(values)) if values else float("nan")


def _label(r: dict) -> str:
    if r["method"] != "diffusion_net":
        return "xyz NN (no network)"
    kind, _, feature = r["feature"].rpartition(" ")
    return f"{kind + ' ' if kind else ''}network ({feature})"


def summarise(records: list[dict]) -> dict:
    """Per dataset: Table 1 (method x condition, acc/prec/rec, mug and all matched), Table 2 (per class
    accuracy, seen/unseen), Table 3 (cross-class accuracy)."""
    out: dict = {}
    for dataset in sorted({r["dataset"] for r in records}):
        rows = [r for r in records if r["dataset"] == dataset]
        matched = [r for r in rows if r["kind"] == "matched"]
        groups: dict[tuple[str, str], list[dict]] = {}
        for r in matched:
            groups.setdefault((_label(r), r["condition"]), []).append(r)
        t1 = []
        for (label, cond), g in sorted(groups.items()):
            per_class = {c: metrics([r for r in g if r["query_class"] == c])
                         for c in sorted({r["query_class"] for r in g})}
            seen = {r["query_class"]: r["seen"] for r in g}
            t1.append({"method": label, "condition": cond, "n": len(g),
                       **{k: float(np.nanmean([v[k] for v in per_class.values()]))
                          for k in ("accuracy", "precision", "recall")},
                       "mug": per_class.get("mug"), "per_class": per_class,
                       "seen_accuracy": _class_mean(per_class, seen, True),
                       "unseen_accuracy": _class_mean(per_class, seen, False)})
        t3 = []
        for r_key in sorted({(_label(r), r["condition"]) for r in rows if r["kind"] == "cross"}):
            for src, tgt in CROSS_CLASS:
                g = [r for r in rows if r["kind"] == "cross" and (_label(r), r["condition"]) == r_key
                     and r["exemplar_class"] == src and r["query_class"] == tgt]
                base = [r for r in matched if (_label(r), r["condition"]) == r_key and r["query_class"] == tgt]
                if g:
                    t3.append({"method": r_key[0], "condition": r_key[1], "source": src, "target": tgt,
                               "accuracy": _mean(g, "accuracy"), "matched_accuracy": _mean(base, "accuracy")})
        out[dataset] = {"table1": t1, "table3": t3, "n_records": len(rows)}
    return out


def markdown(summary: dict, meta: dict) -> str:
    lines = ["# Affordance transfer on partial clouds (paper Tables 1-3 on our data)", "",
             f"Settings: `{json.dumps(meta['settings'])}`; models: {meta['models']}; {meta['elapsed_s']:.0f} s.",
             "Accuracy, precision, recall in %, mean over classes (class-matched transfer unless noted). "
             "`aligned` = random pose + our part-centre alignment; `rotated` = random pose, centre and "
             "scale only (no alignment); `no_centres` = random pose, aligned without part centres (PCA); "
             "`canonical` = the query left in its canonical frame.", ""]
    for dataset, s in summary.items():
        lines += [f"## {dataset}", "", "### Table 1: methods, alignment and feature types", "",
                  "| method | condition | accuracy | precision | recall | mug acc | mug prec | mug rec "
                  "| seen acc | unseen acc |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["table1"]:
            mug = r["mug"] or {"accuracy": np.nan, "precision": np.nan, "recall": np.nan}
            lines.append(f"| {r['method']} | {r['condition']} | {r['accuracy']:.1f} | {r['precision']:.1f} | "
                         f"{r['recall']:.1f} | {mug['accuracy']:.1f} | {mug['precision']:.1f} | {mug['recall']:.1f} | "
                         f"{r['seen_accuracy']:.1f} | {r['unseen_accuracy']:.1f} |")
        classes = sorted({c for r in s["table1"] for c in r["per_class"]})
        lines += ["", "### Table 2: accuracy per class", "",
                  "| method | condition | " + " | ".join(classes) + " |", "|---|---|" + "---|" * len(classes)]
        for r in s["table1"]:
            cells = [f"{r['per_class'][c]['accuracy']:.1f}" if c in r["per_class"] else "-" for c in classes]
            lines.append(f"| {r['method']} | {r['condition']} | " + " | ".join(cells) + " |")
        if s["table3"]:
            lines += ["", "### Table 3: cross-class transfer (accuracy; class-matched baseline in brackets)", "",
                      "| method | condition | source -> target | accuracy | matched |", "|---|---|---|---|---|"]
            for r in s["table3"]:
                lines.append(f"| {r['method']} | {r['condition']} | {r['source']} -> {r['target']} | "
                             f"{r['accuracy']:.1f} | {r['matched_accuracy']:.1f} |")
        lines.append("")
    return "\n".join(lines)


def evaluate(settings: EvalSettings, models: dict[str, Path], data_dir: Path | None,
             cache_root: Path | None = None, progress=None) -> tuple[dict, list[dict]]:
    """Run every case; returns ``(summary with meta, records)``. ``cache_root`` keeps generated
    shapes (``shapes/``) and operators (``operators/``)."""
    started = time.monotonic()
    ops_cache = None if cache_root is None else cache_root / "operators"
    transferers = {f: Transferer(p, cache_dir=ops_cache) for f, p in models.items()}
    if models:  # the same architecture, randomly initialised: does training do the work?
        feature, path = next(iter(models.items()))
        transferers[f"untrained {feature}"] = Transferer(path, cache_dir=ops_cache)
        transferers[f"untrained {feature}"].randomise(settings.seed)
    transferers["-"] = Transferer(None, cache_dir=ops_cache)
    cases = list(procedural_cases(settings, cache_root))
    if settings.real and data_dir is not None and (data_dir / "manifest.json").exists():
        cases += list(real_cases(data_dir, settings))
    rng = np.random.default_rng(settings.seed)
    records: list[dict] = []
    for i, case in enumerate(cases):
        records += run_case(case, transferers, settings, rng)
        if progress is not None:
            progress(i + 1, len(cases))
    meta = {"settings": settings.__dict__ | {"classes": list(settings.classes or [])},
            "models": {f: p.name for f, p in models.items()}, "elapsed_s": time.monotonic() - started,
            "n_cases": len(cases)}
    return {"meta": meta, "summary": summarise(records)}, records


# --------------------------------------------------------------------------------------------------
# retrieval by shape
# --------------------------------------------------------------------------------------------------


def evaluate_retrieval(data_dir: Path | None, *, shapes_per_class: int = 2, views: int = 3, seed: int = 0,
                       cache_root: Path | None = None) -> dict:
    """Top-1 class accuracy of :class:`~services.transfer.retrieval.ShapeIndex` over the exemplar
    library on held-out partial views (procedural test seeds, and the real scans of classes the
    library has), and, with the query's own class left out, which class each query retrieves."""
    from database.exemplars import load_library
    from database.shapes import CLASSES
    from services.transfer.retrieval import ShapeIndex

    index = ShapeIndex()
    for ex in load_library():
        index.add(ex.id, ex.object_class, ex.vertices, ex.faces)
    library_classes = set(index.classes.values())
    queries = [("procedural", generated_shape(c, TEST_SEED + i, cache_root)) for c in CLASSES
               for i in range(shapes_per_class)]
    if data_dir is not None and (data_dir / "manifest.json").exists():
        queries += [("real", shape) for shape, _ in real_shapes(data_dir) if shape.object_class in library_classes]
    rng = np.random.default_rng(seed)
    rows = []
    for dataset, q in queries:
        for view in range(views):
            points = render_partial(q, rng)[0]
            ranked = index.rank(points)
            loco = index.rank(points, exclude_classes=[q.object_class])
            rows.append({"dataset": dataset, "query": q.name, "class": q.object_class, "view": view,
                         "top1": ranked[0].object_class, "similarity": round(ranked[0].similarity, 3),
                         "left_out_top1": loco[0].object_class, "left_out_similarity": round(loco[0].similarity, 3)})
    out: dict = {"signature": "extents + D2 + width profile, best of the exemplar's ray-cast views", "datasets": {}}
    for dataset in sorted({r["dataset"] for r in rows}):
        rs = [r for r in rows if r["dataset"] == dataset]
        left_out: dict[str, dict[str, int]] = {}
        for r in rs:
            counts = left_out.setdefault(r["class"], {})
            counts[r["left_out_top1"]] = counts.get(r["left_out_top1"], 0) + 1
        out["datasets"][dataset] = {
            "n": len(rs), "top1_accuracy": round(100.0 * float(np.mean([r["top1"] == r["class"] for r in rs])), 1),
            "mean_similarity": round(float(np.mean([r["similarity"] for r in rs])), 3),
            "left_out_mean_similarity": round(float(np.mean([r["left_out_similarity"] for r in rs])), 3),
            "left_out_retrieves": left_out}
    out["rows"] = rows
    return out
