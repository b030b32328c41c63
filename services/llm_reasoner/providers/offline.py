"""The ``offline`` provider: reasons from the knowledge table, no network, no model weights.

- task: the task is read (:meth:`KnowledgeTable.read_task`): the function it asks of the object
  (from its verb, else from what it is done to) and the part it names as doing the work, if it
  names one ("with the back of the handle"). Then, in order:
  1. the object's conventional use for that function (the table's ``uses``), unless the task
     names another working part than that use keeps free;
  2. a named working part stays free and the person holds another part (a grippable one if any);
  3. a derivation from what the parts afford: the part that affords the function's acts stays
     free, a grippable other part is held (else the other part: a toothbrush pushing a pin with
     its handle end is held by the head);
  4. a function no part is known to afford (a knife to open a jar): the conventional use at low
     confidence: a person asked for a tool for an odd job holds it as usual;
  5. a task whose verb the lexicon does not know: the conventional use at lower confidence still,
     the rationale saying it is a fallback;
  an unknown object: ``object_class`` None, no parts (the pipeline looks for an exemplar by shape),
  but ``task_function`` and the rationale say what the task needs.
- localise: chain segmentation of the regions against the parts' shape priors.
- match: exemplars scored by task similarity, object similarity (tag overlap) and how well the
  query's held / free parts map onto the exemplar's held / other parts. For an object it does not
  know, offered exemplars retrieved by shape (``shape_similarity``): the task is read for the object
  and each exemplar's own parts are asked to do that work (:func:`match_by_function`).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from database.knowledge import KnowledgeTable, PartInfo, Resolved, TaskReading, jaccard, load_knowledge
from services.llm_reasoner.localisation import region_features, segment_regions
from services.llm_reasoner.providers import PROVIDERS, Deadline, ProviderResult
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

#: Confidence of a conventional use, of one derived from affordances (or a named working part), of
#: one where the person must hold a part not made for gripping, of the conventional use for a task
#: no part affords, of the conventional use for a task not understood, of an honest refusal.
LISTED_CONFIDENCE = 0.9
DERIVED_CONFIDENCE = 0.6
AWKWARD_HOLD_CONFIDENCE = 0.5
CONVENTIONAL_CONFIDENCE = 0.3
FALLBACK_CONFIDENCE = 0.25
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


def _hold_other(parts: dict[str, PartInfo], free: list[str]) -> tuple[list[str], float]:
    """The parts the person holds when ``free`` must stay free: the grippable others, else (a part
    not made to be held) all the others at :data:`AWKWARD_HOLD_CONFIDENCE`."""
    grippable = [n for n, p in parts.items() if "grip" in p.affords and n not in free]
    if grippable:
        return grippable, DERIVED_CONFIDENCE
    return [n for n in parts if n not in free], AWKWARD_HOLD_CONFIDENCE


def derive_use(table: KnowledgeTable, parts: dict[str, PartInfo], function: str,
               object_label: str) -> UseOfParts | None:
    """From affordances: parts that afford the function's acts stay free, the others are held."""
    acts = set(table.functions[function].acts)
    free = [n for n, p in parts.items() if acts & set(p.affords)]
    human, confidence = _hold_other(parts, free)
    if not free or not human:
        return None
    how = f"Hold the {object_label} by the {_join(human)} and use the {_join(free)} to {function}."
    held_why = (parts[human[0]].function if confidence == DERIVED_CONFIDENCE else
                "is not made to be held, but it is the part left when the other does the work")
    rationale = (f"The {_join(free)} {parts[free[0]].function} and must stay free to {function}; "
                 f"the {_join(human)} {held_why}.")
    return UseOfParts(human, free, how, rationale, confidence)


def working_part_use(parts: dict[str, PartInfo], working: str, task_text: str, object_label: str) -> UseOfParts | None:
    """The task names the part doing the work: it stays free, the person holds another."""
    human, confidence = _hold_other(parts, [working])
    if not human:
        return None
    return UseOfParts(human, [working],
                      f"Hold the {object_label} by the {_join(human)} and do the work with the {working}.",
                      f"The task ({task_text!r}) names the {working} as the part doing the work, so it must "
                      f"stay free; the person holds the {_join(human)}.", confidence)


def conventional_use(table: KnowledgeTable, obj: Resolved, reading: TaskReading, task_text: str) -> UseOfParts | None:
    """The object's usual use, for a task no part affords or a task not understood (a fallback)."""
    info = table.objects[obj.key]
    if not info.uses:
        return None
    usual = info.uses[0]
    held = _join(list(usual.human_parts))
    how = f"Hold the {obj.key} as for its usual use ({usual.function}): by the {held}."
    if reading.function is None:
        return UseOfParts(list(usual.human_parts), list(usual.free_parts), how,
                          f"Fallback: the offline reasoner does not know what {task_text!r} asks of a {obj.key}, "
                          f"so it gives the conventional use: a {obj.key} is held by the {held}.",
                          FALLBACK_CONFIDENCE * obj.score)
    acts = ", ".join(table.functions[reading.function].acts)
    return UseOfParts(list(usual.human_parts), list(usual.free_parts), how,
                      f"No part of a {obj.key} is known to afford what {task_text!r} needs ({acts}); a person "
                      f"asked for it anyway holds it as usual, by the {held}.",
                      CONVENTIONAL_CONFIDENCE * obj.score * reading.score)


def use_of_parts(table: KnowledgeTable, obj: Resolved, reading: TaskReading, task_text: str) -> UseOfParts | None:
    """How the person holds the object for the task read as ``reading`` (see the module's list)."""
    info = table.objects[obj.key]
    parts = {p.name: p for p in info.parts}
    factor = obj.score * (reading.score if reading.function else 1.0)
    listed = info.use(reading.function) if reading.function else None
    if listed is not None and reading.working_part not in (None, *listed.free_parts):
        listed = None  # the task works with another part than the usual use does
    found: UseOfParts | None = None
    if listed is not None:
        found = UseOfParts(list(listed.human_parts), list(listed.free_parts), listed.how, listed.rationale,
                           LISTED_CONFIDENCE)
    elif reading.working_part is not None:
        found = working_part_use(parts, reading.working_part, task_text, obj.key)
    elif reading.function is not None:
        found = derive_use(table, parts, reading.function, obj.key)
    if found is not None:
        return UseOfParts(found.human, found.free, found.how, found.rationale, found.confidence * factor)
    return conventional_use(table, obj, reading, task_text)


def _needs(table: KnowledgeTable, reading: TaskReading) -> str:
    if reading.function is None:
        return "the offline reasoner does not know what the task asks of it"
    acts = " or ".join(table.functions[reading.function].acts)
    return f"the task asks for a part that can {acts} (read from {reading.cue})"


def reason_task(table: KnowledgeTable, object_name: str, task_text: str) -> TaskAnswer:
    obj = table.resolve_object(object_name)
    reading = table.read_task(task_text, obj.key if obj else None)
    if obj is None:
        return TaskAnswer(object_class=None, how_task_is_done="", human_parts=[], free_parts=[],
                          confidence=0.0, task_function=reading.function,
                          rationale=f"{object_name!r} is not in the knowledge table; the offline reasoner "
                                    f"does not guess the parts of objects it does not know; {_needs(table, reading)}.")
    use = use_of_parts(table, obj, reading, task_text)
    if use is None:
        return TaskAnswer(object_class=obj.key, how_task_is_done="", human_parts=[], free_parts=[],
                          confidence=UNKNOWN_CONFIDENCE, task_function=reading.function,
                          rationale=f"No use of a {obj.key} is known and {_needs(table, reading)}.")
    return TaskAnswer(object_class=obj.key, how_task_is_done=use.how, human_parts=use.human,
                      free_parts=use.free, rationale=use.rationale, confidence=round(use.confidence, 3),
                      task_function=reading.function)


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


def _score_exemplar(table: KnowledgeTable, obj_key: str | None, function: str, query: dict[str, PartInfo | None],
                    human: list[str], free: list[str], ex: ExemplarSummary) -> _Candidate:
    ex_obj = table.resolve_object(ex.object_class)
    ex_task = table.resolve_task(ex.task)
    task_sim = table.task_similarity(function, ex_task.key) if ex_task else 0.0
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
    detail = (f"task {function!r} vs {ex.task!r} {task_sim:.2f}, object vs {ex.object_class!r} {obj_sim:.2f}, "
              f"part structure {structure:.2f}")
    return _Candidate(ex, score, mapping, alignment, detail)


def use_on_exemplar(table: KnowledgeTable, reading: TaskReading, ex: ExemplarSummary) -> UseOfParts:
    """How a person would hold an object shaped like ``ex`` for the task read as ``reading`` (read
    for the object itself, not for the exemplar's class): the exemplar's parts, as the table knows
    its class (else as it knows such parts in general), that afford the task's function stay free
    and a grippable other is held (:func:`derive_use`); where none affords it, or the task was not
    understood, the exemplar's own held parts at :data:`CONVENTIONAL_CONFIDENCE` /
    :data:`FALLBACK_CONFIDENCE`."""
    ex_obj = table.resolve_object(ex.object_class)
    parts = {n: info for n in ex.part_names
             if (info := table.part_info(ex_obj.key if ex_obj else None, n)) is not None}
    derived = derive_use(table, parts, reading.function, ex.object_class) if reading.function else None
    if derived is not None:
        return UseOfParts(derived.human, derived.free, derived.how, derived.rationale,
                          derived.confidence * reading.score)
    free = [n for n in ex.part_names if n not in ex.human_parts]
    usual = f"held as the {ex.object_class} usually is, by the {_join(list(ex.human_parts))}"
    if reading.function is None:
        why = f"Fallback: the offline reasoner does not know what the task asks of it, so it is {usual}."
        confidence = FALLBACK_CONFIDENCE
    else:
        why = (f"No part of a {ex.object_class} is known to afford what the task needs "
               f"({', '.join(table.functions[reading.function].acts)}), so it is {usual}.")
        confidence = CONVENTIONAL_CONFIDENCE * reading.score
    return UseOfParts(list(ex.human_parts), free, usual.capitalize() + ".", why, confidence)


def match_by_function(table: KnowledgeTable, request: MatchRequest) -> MatchAnswer:
    """An object the table does not know, with the exemplars retrieved because they look like it
    (``shape_similarity``): the task is read for the object (its function, from the task's words
    alone), each exemplar's parts are asked to do that work (:func:`use_on_exemplar`) and the
    exemplar whose shape similarity times the confidence of that use is highest wins (ties: the
    order given). The query's parts are the exemplar's (the object is taken to be shaped like it);
    ``human_parts_on_exemplar`` are the parts the person holds *for this task*."""
    reading = table.read_task(request.task_text)
    scored = [(ex.shape_similarity or 0.0, -i, ex, use_on_exemplar(table, reading, ex))
              for i, ex in enumerate(request.exemplars)]
    scored = [s for s in scored if s[3].human and s[3].free]
    if not scored:
        return _no_match("No exemplar has a part to hold and a part left free.")
    similarity, _, ex, use = max(scored, key=lambda s: (s[0] * s[3].confidence, s[1]))
    held, free = use.human, use.free
    mapping = [PartPair(query_part=p, exemplar_part=p) for p in [*held, *free]]
    rationale = (f"{request.object_name!r} is not in the knowledge table; {_needs(table, reading)}. It looks like "
                 f"{ex.id} (shape similarity {similarity:.2f}): {use.rationale}")
    return MatchAnswer(exemplar_id=ex.id, part_mapping=mapping, alignment_parts=[mapping[0], mapping[len(held)]],
                       human_parts_on_exemplar=held, confidence=round(min(1.0, similarity * use.confidence), 3),
                       rationale=rationale[:2000])


def match_exemplar(table: KnowledgeTable, request: MatchRequest) -> MatchAnswer:
    if not request.exemplars:
        return _no_match("The exemplar library is empty.")
    obj = table.resolve_object(request.object_name)
    obj_key = obj.key if obj else None
    if obj is None and not request.query_parts and all(e.shape_similarity is not None for e in request.exemplars):
        return match_by_function(table, request)  # retrieved by shape: the object is taken to be shaped like them
    reading = table.read_task(request.task_text, obj_key)
    function = reading.function or (table.objects[obj_key].uses[0].function
                                    if obj_key and table.objects[obj_key].uses else None)
    if function is None:
        return _no_match(f"The offline reasoner does not know the task {request.task_text!r}.")
    names = list(request.query_parts) or (table.objects[obj_key].part_names if obj_key else [])
    if not names:
        return _no_match(f"{request.object_name!r} is not in the knowledge table and no parts were given.")
    query = {n: table.part_info(obj_key, n) for n in names}
    use = None
    if obj is not None:
        axial = table.objects[obj.key].part_names
        table_use = use_of_parts(table, obj, reading, request.task_text)
        if table_use is not None:
            as_query = {table.canonical_part(n, axial): n for n in names}
            human = [as_query[p] for p in table_use.human if p in as_query]
            free = [as_query[p] for p in table_use.free if p in as_query]
            use = (human, free, table_use.confidence) if human and free else None
    if use is None:
        known = {n: i for n, i in query.items() if i is not None}
        derived = derive_use(table, known, function, request.object_name)
        if derived is None:
            return _no_match(f"The offline reasoner cannot tell which part of {request.object_name!r} "
                             f"is held to {function} and which must stay free.")
        use = (derived.human, derived.free, derived.confidence * (1.0 if obj else GENERIC_FACTOR))
    human, free, use_conf = use
    candidates = [_score_exemplar(table, obj_key, function, query, human, free, ex)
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


@PROVIDERS.register("offline")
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
