"""The methods (the table's rows) on one rendered trial, all on the same perception reply, all through
the services' own handlers: the grasp they choose is scored by :mod:`.truth`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cli.evaluation.toh.truth import RenderedTrial, area_scores, closing_region_counts, is_success

#: The failure of a trial whose plan said honestly that no grasp leaves the part free.
REFUSED = "refused honestly: no grasp leaves the part free"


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
