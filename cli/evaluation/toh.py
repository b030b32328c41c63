"""Task-oriented handover (TOH) grasp success: the paper's Table 4 (Sec. 4.4) on our data.

A benchmark of object-task pairs in three groups (conventional simple, conventional complex,
unconventional), each with the part the person holds for the task (ground truth). Every pair is
rendered (:mod:`database.render`) with procedural shapes and, when ``../shared/data`` is present,
the real scans of its class, from several random viewpoints, with fixed seeds.

A trial succeeds when the chosen grasp's closing region (the volume between the finger pads of the
grasp planner's hand, :class:`services.grasp_planner.gripper.ParallelJawHand`) holds no point of the
person's part and holds the object: the test uses dense samples of the whole placed mesh with their
ground-truth part, so the unseen side of the object counts too.

Methods (rows), all on the same perception reply of a trial, all through the services' own handlers
(called in this process, no transport; see :class:`cli.bench.InProcessBus`):

- task-agnostic best grasp: the planner with zero heat (quality and reachability alone);
- part reasoning only (LLM-Handover-like): the reasoner's task answer and its part labels on the
  coarse regions; the human area is the points of the regions labelled with a held part; no transfer;
- same-class affordance only (OS-TOG-like): one per-object, task-agnostic affordance transferred
  from the library's exemplar of the same class (the object's conventional use), none otherwise;
- ours with the offline reasoner: the full :class:`shared.pipeline.Pipeline`;
- ours with an OpenAI-compatible reasoner (``AFT_LLM_PROVIDER=openai``), when configured;
- ours with the ground-truth affordance (upper bound): the person's part is the human area.

Rates: a pair's rate is its share of successful trials; a group's is the mean of its pairs' rates;
the average is the mean over all pairs.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from database.shapes import LabelledMesh
from services.grasp_planner.gripper import FRANKA_HAND, ParallelJawHand, points_in_boxes

log = logging.getLogger(__name__)

GROUPS: tuple[str, ...] = ("conventional_simple", "conventional_complex", "unconventional")


@dataclass(frozen=True)
class TohPair:
    """An object class, the task sentence, its group and the part the person holds (a part name of
    the class's meshes, procedural and real alike)."""

    object_class: str
    task: str
    group: str
    human_part: str
    why: str = ""

    @property
    def key(self) -> str:
        return f"{self.object_class}/{self.task}"


PAIRS: tuple[TohPair, ...] = (
    TohPair("mug", "drink", "conventional_simple", "handle"),
    TohPair("knife", "cut the bread", "conventional_simple", "handle"),
    TohPair("hammer", "hammer a nail", "conventional_simple", "handle"),
    TohPair("pan", "cook", "conventional_simple", "handle"),
    TohPair("spoon", "stir the soup", "conventional_simple", "handle"),
    TohPair("screwdriver", "tighten a screw", "conventional_simple", "handle"),
    TohPair("bottle", "pour water", "conventional_simple", "body"),
    TohPair("fork", "eat", "conventional_simple", "handle"),
    TohPair("scissors", "cut paper", "conventional_complex", "handles"),
    TohPair("toothbrush", "brush teeth", "conventional_complex", "handle"),
    TohPair("wrench", "tighten a bolt", "conventional_complex", "handle"),
    TohPair("ladle", "serve soup", "conventional_complex", "handle"),
    TohPair("spatula", "flip pancakes", "conventional_complex", "handle"),
    TohPair("flashlight", "look under the bed", "conventional_complex", "body"),
    TohPair("screwdriver", "hammer a nail", "unconventional", "shaft",
            "the person holds the shaft and strikes with the heavy, blunt handle end"),
    TohPair("spoon", "open a jar", "unconventional", "bowl",
            "the person holds the bowl and pries the lid with the narrow handle end"),
    TohPair("toothbrush", "push a pin", "unconventional", "head",
            "the person holds the head and pushes the pin with the blunt handle end"),
    TohPair("wrench", "hammer a nail", "unconventional", "handle",
            "the person holds the handle and strikes with the heavy head"),
    TohPair("knife", "open a jar", "unconventional", "handle",
            "the person holds the handle and pries the lid with the tip of the blade"),
)

#: A few pairs for a quick run (tests, smoke checks): one per group.
QUICK_PAIRS: tuple[str, ...] = ("mug/drink", "wrench/tighten a bolt", "screwdriver/hammer a nail")

#: Shape seeds of the procedural test objects (disjoint from the exemplar library's 1-4).
SHAPE_SEED = 7100
#: Surface samples per square metre of the ground-truth mesh (one per 2 mm^2).
SAMPLES_PER_M2 = 5e5
#: Object samples the closing region must hold for the grasp to hold the object.
MIN_HELD_POINTS = 10
#: The failure of a trial whose plan said honestly that no grasp leaves the part free.
REFUSED = "refused honestly: no grasp leaves the part free"


@dataclass(frozen=True)
class TohSettings:
    """Procedural shapes per pair, viewpoints per shape, the real scans, which pairs (keys; empty =
    all), the base seed."""

    shapes_per_pair: int = 2
    views: int = 2
    real: bool = True
    pairs: tuple[str, ...] = ()
    seed: int = 0
    #: Leave-one-class-out: these classes, one at a time, removed from everything the reasoner and
    #: the transfer may use, and only their pairs run (empty: the regular benchmark).
    leave_out: tuple[str, ...] = ()

    def selected(self) -> list[TohPair]:
        unknown = set(self.pairs) - {p.key for p in PAIRS}
        if unknown:
            raise ValueError(f"unknown pairs {sorted(unknown)}; known: {', '.join(p.key for p in PAIRS)}")
        classes = {p.object_class for p in PAIRS}
        if set(self.leave_out) - classes:
            raise ValueError(f"unknown classes {sorted(set(self.leave_out) - classes)}; "
                             f"known: {', '.join(sorted(classes))}")
        return [p for p in PAIRS if (not self.pairs or p.key in self.pairs)
                and (not self.leave_out or p.object_class in self.leave_out)]


def leave_out_classes(names: list[str]) -> tuple[str, ...]:
    """``--leave-out`` arguments: class names, or ``all`` for every class of the benchmark."""
    if "all" in names:
        return tuple(dict.fromkeys(p.object_class for p in PAIRS))
    return tuple(dict.fromkeys(names))


QUICK = TohSettings(shapes_per_pair=1, views=1, real=False, pairs=QUICK_PAIRS)


# --------------------------------------------------------------------------------------------------
# ground truth and the success test (pure)
# --------------------------------------------------------------------------------------------------


def surface_samples(vertices: np.ndarray, faces: np.ndarray, part_labels: np.ndarray, n: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform points (n, 3) on the triangle mesh and their part labels (n,): the label of
    the nearest corner of the triangle hit (as the renderer labels pixels)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], axis=1)
    points = np.einsum("nk,nkd->nd", bary, tri[f])
    labels = part_labels[faces[f, np.argmax(bary, axis=1)]]
    return points, labels


def mesh_area_m2(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def closing_region_box(width_m: float, hand: ParallelJawHand = FRANKA_HAND) -> np.ndarray:
    """(2, 3) min / max corners, grasp frame, of the volume between the finger pads at opening
    ``width_m`` (the hand's closing region: |x| < breadth / 2, |y| < width / 2, z over the fingers)."""
    b = hand.finger_breadth_m / 2
    return np.array([[-b, -width_m / 2, hand.finger_base_z_m], [b, width_m / 2, hand.tip_z_m]])


def closing_region_counts(T_world_grasp: np.ndarray, width_m: float, points: np.ndarray, human: np.ndarray,
                          hand: ParallelJawHand = FRANKA_HAND) -> tuple[int, int]:
    """Object points (N, 3) world and their person's-part mask (N,) -> (points, person's-part points)
    inside the grasp's closing region."""
    T = np.asarray(T_world_grasp, dtype=float)
    local = (np.asarray(points, dtype=float) - T[:3, 3]) @ T[:3, :3]
    inside = points_in_boxes(local[None], closing_region_box(width_m, hand)[None])[0]
    return int(inside.sum()), int((inside & np.asarray(human, dtype=bool)).sum())


def is_success(n_object: int, n_human: int, min_object: int = MIN_HELD_POINTS) -> bool:
    """The grasp holds the object and leaves the person's part free."""
    return n_object >= min_object and n_human == 0


def area_scores(predicted: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Precision and recall of a predicted human area (N,) against the person's part (N,)."""
    p, t = np.asarray(predicted, bool), np.asarray(truth, bool)
    tp = float(np.sum(p & t))
    return {"precision": round(tp / float(p.sum()), 3) if p.any() else 0.0,
            "recall": round(tp / float(t.sum()), 3) if t.any() else 0.0}


# --------------------------------------------------------------------------------------------------
# trials
# --------------------------------------------------------------------------------------------------


@dataclass
class Trial:
    """One rendered scene of one pair: the object, where it lies, the camera seed."""

    pair: TohPair
    source: str  # procedural | real
    shape: str
    mesh: LabelledMesh
    view: int
    seed: int


def _real_meshes(data_dir: Path | None) -> dict[str, list[tuple[str, LabelledMesh]]]:
    """Real scans by class (empty when the data folder is absent)."""
    if data_dir is None or not (data_dir / "manifest.json").is_file():
        return {}
    from database.real import load_object, object_ids

    out: dict[str, list[tuple[str, LabelledMesh]]] = {}
    for object_id in object_ids(data_dir):
        o = load_object(object_id, data_dir)
        mesh = LabelledMesh(o.vertices, o.faces, o.part_labels, o.part_names, o.object_class)
        out.setdefault(o.object_class, []).append((o.id, mesh))
    return out


def trials(settings: TohSettings, data_dir: Path | None) -> Iterator[Trial]:
    """Every (pair, shape, viewpoint) of the benchmark, deterministic for the settings."""
    from database.shapes import generate

    real = _real_meshes(data_dir) if settings.real else {}
    shapes: dict[tuple[str, int], LabelledMesh] = {}
    for k, pair in enumerate(settings.selected()):
        objects: list[tuple[str, str, LabelledMesh]] = []
        for i in range(settings.shapes_per_pair):
            key = (pair.object_class, SHAPE_SEED + i)
            if key not in shapes:
                shapes[key] = generate(*key)
            objects.append(("procedural", f"{pair.object_class}_{SHAPE_SEED + i}", shapes[key]))
        objects += [("real", name, mesh) for name, mesh in real.get(pair.object_class, [])
                    if pair.human_part in mesh.part_names]
        for j, (source, name, mesh) in enumerate(objects):
            for view in range(settings.views):
                yield Trial(pair, source, name, mesh, view, seed=int(np.random.default_rng(
                    [settings.seed, k, j, view]).integers(2**31)))


@dataclass
class RenderedTrial:
    """The scene of a trial with its ground truth: surface samples (S, 3) world, their person's-part
    mask (S,)."""

    trial: Trial
    scene: Any
    frame: Any
    gt_points: np.ndarray
    gt_human: np.ndarray
    part_id: int

    def cloud_human(self, pixel_index: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the perceived points (by ``row * W + col``) lie on the person's part."""
        pix = np.asarray(pixel_index)
        return (self.scene.instance_ids.ravel()[pix] == 1) & (self.scene.part_ids.ravel()[pix] == self.part_id)


def render_trial(trial: Trial) -> RenderedTrial:
    """The object on the table in a random resting yaw, seen from a random robot-camera pose."""
    from database.render import place_on_table, render, sample_camera_pose
    from shared.scene import scene_to_frame

    rng = np.random.default_rng(trial.seed)
    placed = place_on_table([trial.mesh], rng)
    target = placed[0].T_world_object[:3, 3].copy()
    target[2] = 0.02
    scene = render(placed, sample_camera_pose(rng, target), seed=int(rng.integers(2**31)))
    m, T = trial.mesh, placed[0].T_world_object
    world = m.vertices @ T[:3, :3].T + T[:3, 3]
    n = int(np.clip(mesh_area_m2(m.vertices, m.faces) * SAMPLES_PER_M2, 5_000, 200_000))
    points, labels = surface_samples(world, m.faces, m.part_labels, n, rng)
    part_id = list(m.part_names).index(trial.pair.human_part)
    return RenderedTrial(trial, scene, scene_to_frame(scene), points, labels == part_id, part_id)


# --------------------------------------------------------------------------------------------------
# the methods
# --------------------------------------------------------------------------------------------------


METHODS: dict[str, str] = {
    "agnostic": "task-agnostic best grasp",
    "part_reasoning": "part reasoning only (LLM-Handover-like)",
    "same_class": "same-class affordance only (OS-TOG-like)",
    "ours_offline": "ours, offline reasoner",
    "ours_transfer_area": "ours, transferred area only (ablation)",
    "ours_xyz": "ours, xyz nearest neighbour instead of the network",
    "ours_untrained": "ours, untrained network (same architecture)",
    "ours_openai": "ours, OpenAI-compatible reasoner",
    "ours_gt": "ours, ground-truth affordance (upper bound)",
}


@dataclass
class Outcome:
    """What one method did on one trial."""

    success: bool
    n_object: int = 0
    n_human: int = 0
    failure: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"success": self.success, "n_object": self.n_object, "n_human": self.n_human,
                "failure": self.failure, **self.info}


class CaseBus:
    """The pipeline's bus for one trial: perception answers with the trial's segment reply (computed
    once for every method), ``match`` sees only ``exemplars`` when given, and every reply is kept by
    method name (the stages' answers, for the analysis, even when a later stage fails), and every
    request too."""

    def __init__(self, inner: Any, segment: Any, exemplars: list[Any] | None = None) -> None:
        self.inner = inner
        self.robot = inner.robot
        self.segment = segment
        self.exemplars = exemplars
        self.replies: dict[str, Any] = {}
        self.requests: dict[str, Any] = {}

    async def call(self, channel: Any, request: Any, **kw: Any) -> Any:
        if (channel.service, channel.method) == ("perception", "segment"):
            reply = self.segment
        else:
            if self.exemplars is not None and channel.method == "match":
                request = request.model_copy(update={"exemplars": self.exemplars})
            self.requests[channel.method] = request
            reply = await self.inner.call(channel, request, **kw)
        self.replies[channel.method] = reply
        return reply


class Evaluator:
    """Runs every method on rendered trials over in-process buses (one per reasoner variant)."""

    def __init__(self, buses: dict[str, Any], exemplars: list[Any]) -> None:
        self.buses = buses
        self.exemplars = exemplars

    def _score(self, rt: RenderedTrial, grasp: Any, info: dict[str, Any], segment: Any = None,
               area: np.ndarray | None = None) -> Outcome:
        """The chosen (first) grasp against the ground truth; a plan that is not task compliant (the
        planner says its best compromise holds the human area) is refused, a failure counted apart
        from a wrong grasp (:data:`REFUSED`). ``good_in_top_k`` counts the planner's
        ranked grasps that would have passed (0: none on offer left the part free); with the
        predicted ``area`` (N,) on the ``segment``'s cloud, ``flagged_in_grasp`` / ``missed_in_grasp``
        count the perceived points of the person's part inside the chosen closing region that the
        area marked / missed."""
        if grasp is None or len(grasp.width_m) == 0:
            return Outcome(False, failure="grasp_planning: NO_GRASP", info={**info, "good_in_top_k": 0})
        counts = [closing_region_counts(np.asarray(T), float(w), rt.gt_points, rt.gt_human)
                  for T, w in zip(grasp.T_world_grasp, grasp.width_m, strict=True)]
        n_object, n_human = counts[0]
        compliant = bool(grasp.task_compliant)
        ok = compliant and is_success(n_object, n_human)
        failure = ("" if ok else REFUSED if not compliant else
                   "holds the person's part" if n_human else "holds too little of the object")
        T, width = np.asarray(grasp.T_world_grasp[0]), float(grasp.width_m[0])
        info = {**info, "grasp_centre_m": np.round(T[:3, 3], 4).tolist(), "width_m": round(width, 4),
                "candidates": grasp.counts.n_ranked, "good_in_top_k": sum(is_success(*c) for c in counts),
                "task_compliant": compliant}
        if not compliant:
            info["compromise_would_pass"] = is_success(n_object, n_human)
        if segment is not None and area is not None:
            human = rt.cloud_human(segment.pixel_index)
            inside, flagged = closing_region_counts(T, width, np.asarray(segment.points_world)[human],
                                                    np.asarray(area, bool)[human])
            info.update(flagged_in_grasp=flagged, missed_in_grasp=inside - flagged)
        return Outcome(ok, n_object, n_human, failure, info)

    async def _plan(self, rt: RenderedTrial, segment: Any, heat: np.ndarray, area: np.ndarray,
                    info: dict[str, Any]) -> Outcome:
        from shared.bus import BusError
        from shared.channels import rpc
        from shared.pipeline import grasp_request

        try:
            grasp = await self.buses["offline"].call(rpc("grasp-planner", "plan_grasp"),
                                                     grasp_request(segment, heat, area))
        except BusError as exc:
            return Outcome(False, failure=f"grasp_planning: {exc.code}", info=info)
        return self._score(rt, grasp, info, segment, area)

    async def _pipeline(self, rt: RenderedTrial, segment: Any, cloud_human: np.ndarray, bus: Any, task: str,
                        exemplars: list[Any] | None = None) -> tuple[Outcome, CaseBus]:
        """The full pipeline on the trial; its grasp is scored even when the handover pose fails."""
        from shared.pipeline import Pipeline, PipelineError

        case_bus = CaseBus(bus, segment, exemplars)
        failure = ""
        try:
            await Pipeline(case_bus).plan(rt.frame, rt.trial.pair.object_class, task)
        except PipelineError as exc:
            failure = f"{exc.stage}: {exc.code}"
        r = case_bus.replies
        info: dict[str, Any] = {
            "human_parts": list(r["task"].human_parts) if "task" in r else [],
            "exemplar": r["match"].exemplar_id if "match" in r else None,
        }
        if "retrieve" in r and r["retrieve"].ranked:
            best = r["retrieve"].ranked[0]
            info.update(exemplar=best.exemplar_id, by_shape={"similarity": round(best.similarity, 3),
                                                             "confidence": r["retrieve"].confidence})
        planned = case_bus.requests.get("plan_grasp")
        area = None if planned is None else np.asarray(planned.human_area)  # what the planner avoided
        if area is not None:
            info["area"] = area_scores(area, cloud_human)
        if failure:
            info["pipeline_error"] = failure
        grasp = r.get("plan_grasp")
        if grasp is None:
            return Outcome(False, failure=failure, info=info), case_bus
        return self._score(rt, grasp, info, segment, area), case_bus

    async def run(self, rt: RenderedTrial) -> dict[str, Outcome]:
        """Every method on one rendered trial."""
        from services.llm_reasoner.reasoner import exemplar_summaries
        from shared.bus import BusError
        from shared.channels import rpc
        from shared.pipeline import Pipeline, held_region_mask
        from shared.wire.perception import SegmentRequest

        pair = rt.trial.pair
        defaults = Pipeline(self.buses["offline"])
        try:
            segment = await self.buses["offline"].call(rpc("perception", "segment"), SegmentRequest(
                frame=rt.frame, object_name=pair.object_class, task_text=pair.task, n_regions=defaults.n_regions,
                max_points=defaults.max_points))
        except BusError as exc:
            failed = Outcome(False, failure=f"perception: {exc.code}")
            return {m: failed for m in METHODS if m != "ours_openai" or "openai" in self.buses}
        cloud_human = rt.cloud_human(segment.pixel_index)
        n = len(cloud_human)
        out: dict[str, Outcome] = {}

        out["agnostic"] = await self._plan(rt, segment, np.zeros(n), np.zeros(n, bool), {})
        out["ours_offline"], ours = await self._pipeline(rt, segment, cloud_human, self.buses["offline"], pair.task)
        if "openai" in self.buses:
            out["ours_openai"], _ = await self._pipeline(rt, segment, cloud_human, self.buses["openai"], pair.task)
        for variant in ("xyz", "untrained"):  # the transfer ablations (leave-one-class-out)
            if variant in self.buses:
                out[f"ours_{variant}"], _ = await self._pipeline(rt, segment, cloud_human, self.buses[variant],
                                                                 pair.task)

        # the ablation: our transferred area alone, without the reasoner's held regions
        transfer = ours.replies.get("transfer")
        if transfer is not None:
            out["ours_transfer_area"] = await self._plan(rt, segment, np.asarray(transfer.human_heat),
                                                         np.asarray(transfer.human_area), {
                "area": area_scores(transfer.human_area, cloud_human)})
        else:
            out["ours_transfer_area"] = replace(out["ours_offline"], info=dict(out["ours_offline"].info))
        # part reasoning only: the same reasoner's task answer and region labels, no transfer
        task, localise = ours.replies.get("task"), ours.replies.get("localise")
        human = list(task.human_parts) if task is not None else []
        area = held_region_mask(segment, localise, human) if localise is not None else np.zeros(n, bool)
        out["part_reasoning"] = await self._plan(rt, segment, area.astype(np.float32), area, {
            "human_parts": human, "area": area_scores(area, cloud_human)})

        same = [e for e in self.exemplars if e.object_class == pair.object_class]
        if same:
            out["same_class"], _ = await self._pipeline(rt, segment, cloud_human, self.buses["offline"],
                                                    same[0].task, exemplar_summaries(same[:1]))
        else:
            out["same_class"] = replace(out["agnostic"], info={**out["agnostic"].info,
                                                                "note": "no same-class exemplar: no affordance"})

        out["ours_gt"] = await self._plan(rt, segment, cloud_human.astype(np.float32), cloud_human, {})
        out["ours_offline"].info["cause"] = failure_cause(out["ours_offline"], out["part_reasoning"])
        return out


def failure_cause(ours: Outcome, part_reasoning: Outcome) -> str:
    """Why the full pipeline failed a trial, first cause first: a stage's error; refused honestly
    (the planner said no grasp leaves the part free); grasp sampling (no
    grasp, or none of the planner's ranked grasps leaves the part free, so no affordance could have
    helped); the affordance missed where the grasp closed on the person's part (``reasoning`` when
    the reasoner's own region labels miss the part too, else ``transfer``); grasp selection (the
    area marked those points and Eq. 1 closed on them anyway); else the unseen side (the grasp
    closed on a part of the person's part the camera did not see)."""
    if ours.success:
        return ""
    if ours.failure and "grasp_planning" not in ours.failure and ":" in ours.failure:
        return ours.failure.split(":")[0]
    if ours.failure == REFUSED:
        return "refused honestly"
    if ours.info.get("good_in_top_k", 0) == 0:
        return "grasp sampling"
    if ours.info.get("missed_in_grasp", 0) > 0:
        reasoning = part_reasoning.info.get("area", {})
        return "reasoning" if reasoning.get("recall", 0.0) < 0.5 else "transfer"
    if ours.info.get("flagged_in_grasp", 0) > 0:
        return "grasp selection"
    return "unseen side"


# --------------------------------------------------------------------------------------------------
# the stack in this process
# --------------------------------------------------------------------------------------------------


def openai_settings() -> Any | None:
    """The reasoner settings from ``AFT_LLM_*`` when they name the openai provider, else ``None``."""
    from services.llm_reasoner.settings import ReasonerSettings
    from shared.settings import load_settings

    settings = load_settings(ReasonerSettings)
    return settings if settings.provider == "openai" else None


def transfer_settings() -> tuple[Any, str]:
    """The transfer settings (``AFT_TRANSFER_*``) and a note: without trained weights the lookup is
    the no-network baseline (xyz nearest neighbour after alignment)."""
    from services.transfer.service import TransferSettings
    from shared.settings import load_settings

    settings = load_settings(TransferSettings)
    if settings.method == "diffusion_net" and not Path(settings.weights).is_file():
        return (settings.model_copy(update={"method": "xyz_nearest"}),
                f"no weights at {settings.weights}: transfer by xyz nearest neighbour after alignment")
    return settings, f"{settings.method} ({Path(settings.weights).name})"


@contextlib.asynccontextmanager
async def in_process_stack(with_openai: bool, leave_out: tuple[str, ...] = (), ablations: bool = True
                           ) -> AsyncIterator[tuple[dict[str, Any], dict[str, str]]]:
    """Perception, reasoner(s), transfer and grasp planner in this process; yields the in-process
    buses (``offline``, and ``openai`` when asked) and notes on what was loaded.

    ``leave_out``: classes removed from the reasoner (:func:`reasoner_without`) and from every
    transfer's library; with ``ablations``, the buses ``xyz`` (xyz nearest neighbour) and
    ``untrained`` (a randomly initialised network of the same architecture) are added."""
    from cli.bench import InProcessBus
    from services.grasp_planner.service import GraspPlannerService
    from services.llm_reasoner.service import ReasonerService
    from services.llm_reasoner.settings import ReasonerSettings
    from services.perception.service import PerceptionService
    from services.transfer.service import TransferService
    from shared.bus import Bus
    from shared.settings import BusSettings

    transfer, transfer_note = transfer_settings()
    local = BusSettings(mode="peer", connect=[], listen=[])
    excluded = {"exclude_classes": list(leave_out)} if leave_out else {}
    reasoner = reasoner_without(ReasonerSettings(provider="offline", audit_log="off"), leave_out)
    services = {"perception": PerceptionService(local),
                "offline": ReasonerService(local, reasoner),
                "transfer": TransferService(local, transfer.model_copy(update=excluded)),
                "grasp-planner": GraspPlannerService(local)}
    openai = openai_settings() if with_openai else None
    if openai is not None:
        services["openai"] = ReasonerService(local, openai)
    variants = {}
    if leave_out and ablations:
        variants = {"xyz": {"method": "xyz_nearest"}, "untrained": {"untrained_seed": 0}}
        for name, update in variants.items():
            services[f"transfer-{name}"] = TransferService(local, transfer.model_copy(update={**excluded, **update}))
    private = await Bus.open(BusSettings(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"]), "eval-toh")
    started = []
    try:
        for svc in services.values():
            svc.bus = private
            await svc.setup()
            started.append(svc)
        shared = {k: services[k] for k in ("perception", "transfer", "grasp-planner")}
        buses = {name: InProcessBus({**shared, "llm-reasoner": services[name]})
                 for name in ("offline", "openai") if name in services}
        for name in variants:
            buses[name] = InProcessBus({**shared, "transfer": services[f"transfer-{name}"],
                                        "llm-reasoner": services["offline"]})
        notes = {"transfer": transfer_note,
                 "openai": (f"{openai.resolved_model()} at {openai.resolved_base_url()}" if openai is not None
                            else "not configured (set AFT_LLM_PROVIDER=openai, AFT_LLM_BASE_URL, AFT_LLM_MODEL, "
                                 "AFT_LLM_API_KEY)")}
        yield buses, notes
    finally:
        for svc in reversed(started):
            await svc.teardown()
        await private.close()


def reasoner_without(settings: Any, classes: tuple[str, ...]) -> Any:
    """``settings`` with ``classes`` removed from what the reasoner knows (their knowledge-table
    entries: names, synonyms, shape priors, uses)."""
    return settings.model_copy(update={"exclude_classes": [*settings.exclude_classes, *classes]})


# --------------------------------------------------------------------------------------------------
# running and summarising
# --------------------------------------------------------------------------------------------------


async def evaluate(settings: TohSettings, data_dir: Path | None, *, with_openai: bool = True,
                   progress: Callable[[int, int], None] | None = None,
                   partial: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """The whole benchmark: ``{"rows", "pairs", "meta"}`` (see :func:`summarise`); ``partial`` gets
    the summary of the trials done so far after each trial (a long run's figures survive it)."""
    from database.exemplars import load_library, without_classes

    todo = list(trials(settings, data_dir))
    real_present = data_dir is not None and (data_dir / "manifest.json").is_file()
    records: list[tuple[Trial, dict[str, Outcome]]] = []
    if progress is not None:
        progress(0, len(todo))
    groups = ([((c,), [t for t in todo if t.pair.object_class == c]) for c in settings.leave_out]
              if settings.leave_out else [((), todo)])
    openai_configured = False
    for left_out, group in groups:
        if not group:
            continue
        async with in_process_stack(with_openai, left_out) as (buses, notes):
            openai_configured = "openai" in buses
            library = without_classes(load_library(), left_out)
            evaluator = Evaluator(buses, library)
            for trial in group:
                records.append((trial, await evaluator.run(render_trial(trial))))
                if progress is not None:
                    progress(len(records), len(todo))
                if partial is not None:
                    partial(summarise(records, openai_configured))
    report = summarise(records, openai_configured)
    report["meta"] = {
        "trials": len(todo), "settings": {"shapes_per_pair": settings.shapes_per_pair, "views": settings.views,
                                          "real": settings.real, "seed": settings.seed,
                                          "leave_out": list(settings.leave_out)},
        "real_scans": ("used" if settings.real and real_present else
                       "skipped (--no-real)" if not settings.real else f"absent: no manifest.json in {data_dir}"),
        "code": _code_version(),
        "success_test": f"closing region of {FRANKA_HAND.finger_breadth_m * 1000:.0f} mm fingers at the "
                        f"commanded opening holds >= {MIN_HELD_POINTS} object surface samples and no sample of "
                        "the person's part",
        **notes,
    }
    return report


def _code_version() -> str:
    """``git describe`` of the checkout the run used (``-dirty`` with uncommitted changes)."""
    import subprocess

    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parents[2],
                              capture_output=True, text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _rate(values: list[bool]) -> float:
    return round(float(np.mean(values)), 4) if values else 0.0


def summarise(records: list[tuple[Trial, dict[str, Outcome]]], openai_configured: bool) -> dict[str, Any]:
    """Rows (per method: group rates and the average, in [0, 1]) and per-pair detail with every trial."""
    pairs: dict[str, dict[str, Any]] = {}
    for trial, outcomes in records:
        p = trial.pair
        entry = pairs.setdefault(p.key, {"object": p.object_class, "task": p.task, "group": p.group,
                                         "human_part": p.human_part, "why": p.why, "trials": []})
        entry["trials"].append({"source": trial.source, "shape": trial.shape, "view": trial.view, "seed": trial.seed,
                                "results": {m: o.to_json() for m, o in outcomes.items()}})
    ran = {m for _, outcomes in records for m in outcomes}
    for entry in pairs.values():
        entry["n_trials"] = len(entry["trials"])
        entry["rates"] = {m: _rate([t["results"][m]["success"] for t in entry["trials"] if m in t["results"]])
                          for m in METHODS if m in ran}
    rows = []
    for method, name in METHODS.items():
        if method == "ours_openai" and not openai_configured:
            rows.append({"method": f"{name} (not configured)", "groups": dict.fromkeys(GROUPS), "average": None})
            continue
        if method not in ran:
            continue
        groups = {g: _group_rate([e["rates"][method] for e in pairs.values() if e["group"] == g]) for g in GROUPS}
        rates = [e["rates"][method] for e in pairs.values()]
        rows.append({"method": name, "groups": groups, "average": round(float(np.mean(rates)), 4) if rates else None})
    return {"rows": rows, "pairs": list(pairs.values())}


def _group_rate(rates: list[float]) -> float | None:
    return round(float(np.mean(rates)), 4) if rates else None


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f}"


def causes(report: dict[str, Any], method: str = "ours_offline") -> dict[str, int]:
    """Failed trials of ``method`` by cause (:func:`failure_cause`)."""
    out: dict[str, int] = {}
    for entry in report["pairs"]:
        for t in entry["trials"]:
            r = t["results"].get(method)
            if r is not None and not r["success"]:
                key = r.get("cause") or r["failure"] or "unknown"
                out[key] = out.get(key, 0) + 1
    return out


def diagnostics(report: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """Per method, over all trials: the share with no grasp, refused honestly (not task compliant),
    with a wrong grasp (one the planner called compliant that holds the person's part or too little),
    failed with no ranked grasp that leaves the part free, the share where some ranked grasp of the
    planner would have passed (the ceiling grasp sampling leaves), and the mean precision / recall of
    the predicted human area on the perceived cloud (methods that predict one)."""
    out: dict[str, dict[str, float | None]] = {}
    results = [t["results"] for e in report["pairs"] for t in e["trials"]]
    for method in METHODS:
        rs = [r[method] for r in results if method in r]
        if not rs:
            continue
        areas = [r["area"] for r in rs if "area" in r]
        out[method] = {
            "no_grasp": _rate(["NO_GRASP" in r["failure"] for r in rs]),
            "refused": _rate([r["failure"] == REFUSED for r in rs]),
            "wrong_grasp": _rate([r["failure"] in ("holds the person's part", "holds too little of the object")
                                  for r in rs]),
            "none_free_on_offer": _rate([not r["success"] and r.get("good_in_top_k", 0) == 0 for r in rs]),
            "good_grasp_on_offer": _rate([r.get("good_in_top_k", 0) > 0 for r in rs]),
            "area_precision": round(float(np.mean([a["precision"] for a in areas])), 3) if areas else None,
            "area_recall": round(float(np.mean([a["recall"] for a in areas])), 3) if areas else None,
        }
    return out


def markdown(report: dict[str, Any]) -> str:
    """The table (success rate %), the per-pair table and the notes."""
    head = ["method", "conv. simple", "conv. complex", "unconventional", "average"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in report["rows"]:
        cells = [_pct(row["groups"][g]) for g in GROUPS] + [_pct(row["average"])]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    methods = [m for m in METHODS if report["pairs"] and m in report["pairs"][0]["rates"]]
    lines += ["", "Per pair (success %, trials):", "",
              "| pair | group | person holds | trials | " + " | ".join(methods) + " |",
              "|" + "---|" * (4 + len(methods))]
    for e in report["pairs"]:
        lines.append(f"| {e['object']} / {e['task']} | {e['group']} | {e['human_part']} | {e['n_trials']} | "
                     + " | ".join(_pct(e["rates"][m]) for m in methods) + " |")
    diag = diagnostics(report)
    lines += ["", "Diagnostics over all trials (%): no grasp at all; refused honestly (the planner said no "
              "grasp leaves the part free); a wrong grasp (called compliant, but holds the person's part or too "
              "little); failed with no ranked grasp that leaves the part free; some ranked grasp of the planner "
              "would have passed; precision / recall of the predicted human area on the perceived cloud:", "",
              "| method | no grasp | refused honestly | wrong grasp | none free on offer | good grasp on offer "
              "| area precision | area recall |", "|---|---|---|---|---|---|---|---|"]
    for method, d in diag.items():
        lines.append(f"| {method} | {_pct(d['no_grasp'])} | {_pct(d['refused'])} | {_pct(d['wrong_grasp'])} | "
                     f"{_pct(d['none_free_on_offer'])} | {_pct(d['good_grasp_on_offer'])} | "
                     f"{_pct(d['area_precision'])} | {_pct(d['area_recall'])} |")
    meta = report.get("meta", {})
    lines += ["", "Failures of ours (offline) by cause: "
              + (", ".join(f"{k} {v}" for k, v in sorted(causes(report).items())) or "none") + "."]
    results = [t["results"] for e in report["pairs"] for t in e["trials"]]
    for method in ("ours_offline", "ours_gt"):
        failed = [r[method] for r in results if method in r and not r[method]["success"]]
        none_free = [r for r in failed if r.get("good_in_top_k", 0) == 0]
        lines.append(f"- {method}: {len(failed)} failed; no grasp on offer leaves the part free in {len(none_free)}"
                     f" (refused honestly {sum(r['failure'] == REFUSED for r in none_free)}); refused honestly in "
                     f"all {sum(r['failure'] == REFUSED for r in failed)}")
    for key in ("trials", "real_scans", "transfer", "openai", "code", "success_test"):
        if key in meta:
            lines.append(f"- {key.replace('_', ' ')}: {meta[key]}")
    return "\n".join(lines) + "\n"


def save_chart(report: dict[str, Any], path: Path) -> None:
    """Grouped bars: one group of bars per benchmark group and the average, one bar per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report["rows"] if r["average"] is not None]
    columns = [*GROUPS, "average"]
    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = 0.8 / max(len(rows), 1)
    for k, row in enumerate(rows):
        values = [row["groups"].get(c) if c != "average" else row["average"] for c in columns]
        xs = np.arange(len(columns)) + (k - (len(rows) - 1) / 2) * width
        ax.bar(xs, [100 * (v or 0.0) for v in values], width, label=row["method"])
    ax.set_xticks(np.arange(len(columns)), [c.replace("_", " ") for c in columns])
    ax.set_ylabel("successful handover grasps (%)")
    ax.set_ylim(0, 105)
    ax.set_title("Task-oriented handover grasps (Table 4 analogue)")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
