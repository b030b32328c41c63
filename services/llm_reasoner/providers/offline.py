"""The ``offline`` provider: reasons from the knowledge table, no network, no model weights.

- task: the table's use of the object for the task; else a derivation from what the parts afford
  (the part that affords the task's act stays free, a grippable other part is held); else, for a
  task it knows that no part of the object is known to afford (a knife to open a jar), the
  object's conventional use at low confidence: a person asked for a tool for an odd job holds it
  as usual, so it is handed over that way; else (an unknown object or task) an honest "I do not
  know" (empty parts, confidence <= 0.05).
- localise: chain segmentation of the regions against the parts' shape priors.
- match: exemplars scored by task similarity, object similarity (tag overlap) and how well the
  query's held / free parts map onto the exemplar's held / other parts.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from database.knowledge import KnowledgeTable, PartInfo, Resolved, jaccard, load_knowledge
from services.llm_reasoner.localisation import region_features, segment_regions
from services.llm_reasoner.providers import Deadline, ProviderResult, register_provider
from services.llm_reasoner.settings import ReasonerSettings
from shared.wire.common import PartPair
from shared.wire.reasoner import (
    ExemplarSummary,
    LocaliseAnswer,
    LocaliseRequest,
    MatchAnswer,
    MatchRequest,
    PartLabel,
    TaskAnswer,
    TaskRequest,
)

#: Confidence of a use listed in the table, of one derived from affordances, of an honest refusal.
LISTED_CONFIDENCE = 0.9
DERIVED_CONFIDENCE = 0.6
CONVENTIONAL_CONFIDENCE = 0.3
UNKNOWN_CONFIDENCE = 0.05
#: Confidence factor when the object is unknown and only generic part knowledge applies.
GENERIC_FACTOR = 0.6
#: Weights of task, object and part-structure similarity in the exemplar score.
MATCH_WEIGHTS = (0.5, 0.3, 0.2)
MIN_MATCH_SCORE = 0.15


# --------------------------------------------------------------------------------------------------
# task reasoning
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UseOfParts:
    """Which of the given part names the person holds and which stay free, and why."""

    human: list[str]
    free: list[str]
    how: str
    rationale: str
    confidence: float


def _join(names: list[str]) -> str:
    return " and ".join(names)


def derive_use(table: KnowledgeTable, parts: dict[str, PartInfo], task: str, object_label: str) -> UseOfParts | None:
    """From affordances: parts that afford the task's act stay free, grippable others are held."""
    acts = set(table.tasks[task].acts)
    free = [n for n, p in parts.items() if acts & set(p.affords)]
    human = [n for n, p in parts.items() if "grip" in p.affords and n not in free]
    if not free or not human:
        return None
    how = f"Hold the {object_label} by the {_join(human)} and use the {_join(free)} to {task}."
    rationale = (f"The {_join(free)} {parts[free[0]].function} and must stay free for the task; "
                 f"the {_join(human)} {parts[human[0]].function}.")
    return UseOfParts(human, free, how, rationale, DERIVED_CONFIDENCE)


def use_of_parts(table: KnowledgeTable, obj: Resolved, task: Resolved) -> UseOfParts | None:
    """The table's use of the object for the task, else a derivation from affordances, else the
    object's conventional (first listed) use."""
    info = table.objects[obj.key]
    use = info.use(task.key)
    factor = obj.score * task.score
    if use is not None:
        return UseOfParts(list(use.human_parts), list(use.free_parts), use.how, use.rationale,
                          LISTED_CONFIDENCE * factor)
    derived = derive_use(table, {p.name: p for p in info.parts}, task.key, obj.key)
    if derived is not None:
        return UseOfParts(derived.human, derived.free, derived.how, derived.rationale, derived.confidence * factor)
    if not info.uses:
        return None
    usual = info.uses[0]
    acts = ", ".join(table.tasks[task.key].acts)
    return UseOfParts(list(usual.human_parts), list(usual.free_parts),
                      f"Hold the {obj.key} as for {usual.task}: by the {_join(list(usual.human_parts))}.",
                      f"No part of a {obj.key} is known to afford what {task.key!r} needs ({acts}); a person "
                      f"asked for it anyway holds it as usual, by the {_join(list(usual.human_parts))}.",
                      CONVENTIONAL_CONFIDENCE * factor)


def reason_task(table: KnowledgeTable, object_name: str, task_text: str) -> TaskAnswer:
    obj = table.resolve_object(object_name)
    if obj is None:
        return TaskAnswer(object_class=None, how_task_is_done="", human_parts=[], free_parts=[],
                          confidence=0.0,
                          rationale=f"{object_name!r} is not in the knowledge table; the offline reasoner "
                                    "does not guess the parts of objects it does not know.")
    task = table.resolve_task(task_text)
    known = ", ".join(u.task for u in table.objects[obj.key].uses)
    if task is None:
        return TaskAnswer(object_class=obj.key, how_task_is_done="", human_parts=[], free_parts=[],
                          confidence=UNKNOWN_CONFIDENCE,
                          rationale=f"The offline reasoner does not know the task {task_text!r}; "
                                    f"it knows a {obj.key} for: {known}.")
    use = use_of_parts(table, obj, task)
    if use is None:
        return TaskAnswer(object_class=obj.key, how_task_is_done="", human_parts=[], free_parts=[],
                          confidence=UNKNOWN_CONFIDENCE,
                          rationale=f"No part of a {obj.key} affords what {task.key!r} needs "
                                    f"({', '.join(table.tasks[task.key].acts)}) and no use of it is known.")
    return TaskAnswer(object_class=obj.key, how_task_is_done=use.how, human_parts=use.human,
                      free_parts=use.free, rationale=use.rationale, confidence=round(use.confidence, 3))


# --------------------------------------------------------------------------------------------------
# part localisation
# --------------------------------------------------------------------------------------------------


def localise_parts(table: KnowledgeTable, request: LocaliseRequest) -> LocaliseAnswer:
    obj = table.resolve_object(request.object_name)
    obj_key = obj.key if obj else None
    names = list(request.known_part_names) or (table.objects[obj_key].part_names if obj_key else [])
    if not names:
        return LocaliseAnswer(labels=[PartLabel(region_index=r.index, part="unknown", confidence=0.0)
                                      for r in request.regions])
    ordered = False
    factor = LISTED_CONFIDENCE * GENERIC_FACTOR
    if obj_key is not None:
        axial = table.objects[obj_key].part_names
        own = [table.canonical_part(n, axial) for n in names]
        if all(own) and len(set(own)) == len(own):
            names = sorted(names, key=lambda n: axial.index(table.canonical_part(n, axial)))
            ordered, factor = True, LISTED_CONFIDENCE
    infos = [table.part_info(obj_key, n) for n in names]
    priors = [dict(i.shape) if i else {} for i in infos]
    features = region_features(request.regions, request.object_length_m)
    seg = segment_regions(features, priors, ordered=ordered)
    labels = [PartLabel(region_index=request.regions[int(features.order[i])].index, part=names[int(seg.labels[i])],
                        confidence=round(float(seg.confidence[i]) * factor, 3))
              for i in range(len(features.order))]
    return LocaliseAnswer(labels=sorted(labels, key=lambda lab: lab.region_index))


# --------------------------------------------------------------------------------------------------
# retrieval + part matching
# --------------------------------------------------------------------------------------------------


def _no_match(rationale: str) -> MatchAnswer:
    return MatchAnswer(exemplar_id=None, part_mapping=[], alignment_parts=[], human_parts_on_exemplar=[],
                       confidence=0.0, rationale=rationale)


def _part_similarity(table: KnowledgeTable, a: PartInfo | None, b: PartInfo | None) -> float:
    if a is None or b is None:
        return 0.0
    generic = list(table.generic_parts)
    ga, gb = table.canonical_part(a.name, generic), table.canonical_part(b.name, generic)
    if ga is not None and ga == gb:
        return 1.0
    return jaccard(a.affords, b.affords)


@dataclass(frozen=True)
class _Candidate:
    exemplar: ExemplarSummary
    score: float
    mapping: list[PartPair]
    alignment: list[PartPair]
    detail: str


def _score_exemplar(table: KnowledgeTable, obj_key: str | None, task_key: str, query: dict[str, PartInfo | None],
                    human: list[str], free: list[str], ex: ExemplarSummary) -> _Candidate:
    ex_obj = table.resolve_object(ex.object_class)
    ex_task = table.resolve_task(ex.task)
    task_sim = table.task_similarity(task_key, ex_task.key) if ex_task else 0.0
    obj_sim = table.object_similarity(obj_key, ex_obj.key) if obj_key and ex_obj else 0.0
    ex_infos = {n: table.part_info(ex_obj.key if ex_obj else None, n) for n in ex.part_names}
    ex_human = [n for n in ex.part_names if n in ex.human_parts]
    ex_other = [n for n in ex.part_names if n not in ex.human_parts]
    mapping, sims, kinds = [], [], []
    for q, info in query.items():
        pool = ex_human if q in human else ex_other
        if not pool:
            continue
        best = max(pool, key=lambda e: _part_similarity(table, info, ex_infos[e]))
        mapping.append(PartPair(query_part=q, exemplar_part=best))
        sims.append(_part_similarity(table, info, ex_infos[best]))
        kinds.append("human" if q in human else "free" if q in free else "other")
    both = "human" in kinds and "free" in kinds
    structure = (sum(sims) / len(sims) if sims else 0.0) * (1.0 if both else 0.5)
    wt, wo, ws = MATCH_WEIGHTS
    score = wt * task_sim + wo * obj_sim + ws * structure
    alignment: list[PartPair] = []
    held = next((p for p, k in zip(mapping, kinds, strict=True) if k == "human"), None)
    if held is not None:
        other = next((p for p, k in zip(mapping, kinds, strict=True)
                      if k == "free" and p.exemplar_part != held.exemplar_part), None)
        alignment = [held, other] if other is not None else []
    detail = (f"task {task_key!r} vs {ex.task!r} {task_sim:.2f}, object vs {ex.object_class!r} {obj_sim:.2f}, "
              f"part structure {structure:.2f}")
    return _Candidate(ex, score, mapping, alignment, detail)


def match_exemplar(table: KnowledgeTable, request: MatchRequest) -> MatchAnswer:
    if not request.exemplars:
        return _no_match("The exemplar library is empty.")
    task = table.resolve_task(request.task_text)
    if task is None:
        return _no_match(f"The offline reasoner does not know the task {request.task_text!r}.")
    obj = table.resolve_object(request.object_name)
    obj_key = obj.key if obj else None
    names = list(request.query_parts) or (table.objects[obj_key].part_names if obj_key else [])
    if not names:
        return _no_match(f"{request.object_name!r} is not in the knowledge table and no parts were given.")
    query = {n: table.part_info(obj_key, n) for n in names}
    use = None
    if obj is not None:
        axial = table.objects[obj.key].part_names
        table_use = use_of_parts(table, obj, task)
        if table_use is not None:
            as_query = {table.canonical_part(n, axial): n for n in names}
            human = [as_query[p] for p in table_use.human if p in as_query]
            free = [as_query[p] for p in table_use.free if p in as_query]
            use = (human, free, table_use.confidence) if human and free else None
    if use is None:
        known = {n: i for n, i in query.items() if i is not None}
        derived = derive_use(table, known, task.key, request.object_name)
        if derived is None:
            return _no_match(f"The offline reasoner cannot tell which part of {request.object_name!r} "
                             f"is held to {task.key} and which must stay free.")
        use = (derived.human, derived.free, derived.confidence * (1.0 if obj else GENERIC_FACTOR))
    human, free, use_conf = use
    candidates = [_score_exemplar(table, obj_key, task.key, query, human, free, ex)
                  for ex in sorted(request.exemplars, key=lambda e: e.id)]
    candidates = [c for c in candidates if len(c.alignment) == 2]
    if not candidates:
        return _no_match("No exemplar has parts onto which both the held and the free parts map.")
    best = max(candidates, key=lambda c: c.score)
    if best.score < MIN_MATCH_SCORE:
        return _no_match(f"No exemplar is functionally similar enough (best {best.exemplar.id}: {best.detail}).")
    held, other = best.alignment
    rationale = (f"{best.exemplar.id} ({best.detail}): the person holds the {held.query_part} like the "
                 f"{held.exemplar_part} of the {best.exemplar.object_class}; the {other.query_part} takes the "
                 f"place of its {other.exemplar_part}.")
    return MatchAnswer(exemplar_id=best.exemplar.id, part_mapping=best.mapping, alignment_parts=best.alignment,
                       human_parts_on_exemplar=list(best.exemplar.human_parts),
                       confidence=round(min(1.0, best.score * use_conf / LISTED_CONFIDENCE), 3), rationale=rationale)


# --------------------------------------------------------------------------------------------------
# the provider
# --------------------------------------------------------------------------------------------------


@register_provider("offline")
class OfflineProvider:
    """Knowledge table + lexical similarity + shape priors; deterministic, no network."""

    name = "offline"
    prompt_version = "table"

    def __init__(self, settings: ReasonerSettings) -> None:
        self.table, digest = load_knowledge(settings.knowledge, exclude_classes=settings.exclude_classes)
        self.model = f"knowledge-v{self.table.version}-{digest}"

    async def task(self, request: TaskRequest, deadline: Deadline) -> ProviderResult[TaskAnswer]:
        return ProviderResult(reason_task(self.table, request.object_name, request.task_text))

    async def localise(self, request: LocaliseRequest, deadline: Deadline) -> ProviderResult[LocaliseAnswer]:
        return ProviderResult(await asyncio.to_thread(localise_parts, self.table, request))

    async def match(self, request: MatchRequest, deadline: Deadline) -> ProviderResult[MatchAnswer]:
        return ProviderResult(match_exemplar(self.table, request))

    async def aclose(self) -> None:
        return None
