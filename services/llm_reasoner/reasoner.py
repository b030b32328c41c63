"""The reasoner core: one provider call per request under a deadline, cache, audit, fallback.

Used by the service handlers and the ``aft-handover reason`` command alike. A call:

1. looks the answer up in the cache (key: provider, model, prompt version, method, request);
2. asks the configured provider within the deadline (``asyncio.timeout``: the settings' timeout,
   shortened to the RPC's own deadline);
3. on a :class:`ProviderError` or a passed deadline: with ``fallback = offline`` answers from the
   offline provider, flagged ``fallback_used`` with the reason; otherwise re-raises the coded error;
4. appends one audit record (request summary, transcript, answer or error, latency, tokens).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from pathlib import Path
from typing import Any, TypeVar

from pydantic import ValidationError

from services.llm_reasoner.audit import AuditLog
from services.llm_reasoner.cache import AnswerCache, cache_key
from services.llm_reasoner.localisation import part_centres, region_summary
from services.llm_reasoner.providers import Deadline, Provider, ProviderError, ProviderResult, make_provider
from services.llm_reasoner.settings import ReasonerSettings
from shared.errors import ErrorCode
from shared.messages import WireModel
from shared.wire.reasoner import (
    ExemplarSummary,
    LocaliseAnswer,
    LocaliseReply,
    LocaliseRequest,
    MatchAnswer,
    MatchReply,
    MatchRequest,
    ObjectConstraint,
    Provenance,
    TaskAnswer,
    TaskReply,
    TaskRequest,
)

log = logging.getLogger(__name__)
A = TypeVar("A", bound=WireModel)

#: Seconds kept back from the RPC deadline: for the fallback answer and the reply's way back.
DEADLINE_MARGIN_S = 0.3


def summarise_request(request: WireModel) -> dict[str, Any]:
    """The request as the audit log keeps it (regions by their descriptors, no crops or indices)."""
    if isinstance(request, LocaliseRequest):
        return {**request.model_dump(mode="json", exclude={"regions"}),
                "regions": [region_summary(r) for r in request.regions]}
    return request.model_dump(mode="json")


def exemplar_summaries(library: list[Any]) -> list[ExemplarSummary]:
    """``database.exemplars.Exemplar``-like objects -> summaries (id, class, task, parts, held)."""
    return [ExemplarSummary(id=e.id, object_class=e.object_class, task=e.task, part_names=list(e.part_names),
                            human_parts=list(e.human_parts)) for e in library]


class Reasoner:
    def __init__(self, settings: ReasonerSettings, primary: Provider, fallback: Provider | None = None,
                 cache: AnswerCache | None = None, audit: AuditLog | None = None) -> None:
        self.settings = settings
        self.primary = primary
        self.fallback = fallback
        self.cache = cache if cache is not None else AnswerCache(None, 0)
        self.audit = audit
        self._library: tuple[tuple[int, int, int] | None, list[ExemplarSummary]] | None = None

    @classmethod
    def from_settings(cls, settings: ReasonerSettings) -> Reasoner:
        primary = make_provider(settings.provider, settings)
        fallback = (make_provider("offline", settings)
                    if settings.fallback == "offline" and settings.provider != "offline" else None)
        audit = None if settings.audit_log.lower() in ("off", "none", "") else AuditLog(Path(settings.audit_log))
        return cls(settings, primary, fallback, AnswerCache(settings.cache_dir, settings.cache_size), audit)

    async def aclose(self) -> None:
        for provider in (self.primary, self.fallback):
            if provider is not None:
                await provider.aclose()

    async def warm_up(self) -> None:
        """Load what the first request needs (the knowledge table, the exemplar library, the constraint
        rules) and, where the offline provider answers, read one exemplar's own task and match it through
        that provider, neither cached nor audited: the first plan after ``up`` costs what a warm one does."""
        table = self._table()
        if table is None:
            return
        from services.llm_reasoner import constraints  # noqa: F401  (the first task reply needs it)
        try:
            library = await self.library()
        except ProviderError:
            return
        offline = next((p for p in (self.primary, self.fallback) if p is not None and p.name == "offline"), None)
        if offline is None:
            return
        e = library[0]
        deadline = Deadline.after(self.settings.timeout_s)
        await offline.task(TaskRequest(object_name=e.object_class, task_text=e.task,
                                       known_part_names=list(e.part_names)), deadline)
        await offline.match(MatchRequest(object_name=e.object_class, task_text=e.task,
                                         query_parts=list(e.part_names), exemplars=library), deadline)

    # ---- the three calls ----------------------------------------------------------------------------

    async def task(self, request: TaskRequest, remaining_s: float | None = None) -> TaskReply:
        if not request.known_part_names:
            request = request.model_copy(update={"known_part_names": await self.object_parts(request.object_name)})
        answer, prov = await self._run("task", request, TaskAnswer, remaining_s)
        return TaskReply(**answer.model_dump(), **prov.model_dump(), object_name=request.object_name,
                         constraints=self.object_constraints(answer))

    async def localise(self, request: LocaliseRequest, remaining_s: float | None = None) -> LocaliseReply:
        answer, prov = await self._run("localise", request, LocaliseAnswer, remaining_s)
        centres = part_centres(request.regions, {lab.region_index: lab.part for lab in answer.labels})
        return LocaliseReply(**answer.model_dump(), **prov.model_dump(), part_centres=centres)

    async def match(self, request: MatchRequest, remaining_s: float | None = None) -> MatchReply:
        if not request.exemplars:
            request = request.model_copy(update={"exemplars": await self.library()})
        answer, prov = await self._run("match", request, MatchAnswer, remaining_s)
        return MatchReply(**answer.model_dump(), **prov.model_dump())

    def _table(self) -> Any:
        """The knowledge table (``None`` where the database package is not installed)."""
        try:
            from database.knowledge import load_knowledge
        except ImportError:
            return None
        return load_knowledge(self.settings.knowledge, exclude_classes=self.settings.exclude_classes)[0]

    def object_constraints(self, answer: TaskAnswer) -> list[ObjectConstraint]:
        """The object-state constraints of the answer's class and task function (:mod:`.constraints`)."""
        table = self._table()
        if table is None:
            return []
        from services.llm_reasoner.constraints import constraints_for  # it needs the database package
        return constraints_for(table, answer.object_class, answer.task_function)

    async def object_parts(self, object_name: str) -> list[str]:
        """The part names of the object ``object_name`` names, from the knowledge table's entry and the
        library's exemplars of that class; empty when neither knows the object (the answer is then not
        checked against parts)."""
        table = self._table()
        if table is None:
            return []
        resolved = table.resolve_object(object_name)
        if resolved is None:
            return []
        parts = list(table.objects[resolved.key].part_names)
        with contextlib.suppress(ProviderError):  # no library: the table's parts alone
            for exemplar in await self.library():
                if exemplar.object_class == resolved.key:
                    parts += [p for p in exemplar.part_names if p not in parts]
        return parts

    async def library(self) -> list[ExemplarSummary]:
        """The database's exemplar library, read again only when its manifest changed (an exemplar
        added: ``database.exemplars.library_stamp``, one ``stat`` a call; reading it is ~30 ms)."""
        try:
            from database.exemplars import library_stamp, load_library
        except ImportError as exc:
            raise ProviderError(ErrorCode.FAILED_PRECONDITION,
                                f"no exemplars in the request and no library to read ({exc})") from None
        stamp = library_stamp()  # before reading: a change during the read is read next time
        if self._library is not None and self._library[0] == stamp:
            return self._library[1]
        summaries = exemplar_summaries(await asyncio.to_thread(load_library))
        if not summaries:
            raise ProviderError(ErrorCode.FAILED_PRECONDITION, "the exemplar library is empty")
        self._library = (stamp, summaries)
        return summaries

    # ---- one call -----------------------------------------------------------------------------------

    def _deadline(self, remaining_s: float | None) -> Deadline:
        budget = self.settings.timeout_s
        if remaining_s is not None:
            budget = min(budget, remaining_s - DEADLINE_MARGIN_S)
        if budget <= 0:
            raise ProviderError(ErrorCode.DEADLINE_EXCEEDED, "no time left before the request's deadline")
        return Deadline.after(budget)

    async def _run(self, method: str, request: WireModel, model: type[A],
                   remaining_s: float | None) -> tuple[A, Provenance]:
        p = self.primary
        key = cache_key(p.name, p.model, p.prompt_version, method, request)
        record: dict[str, Any] = {"method": method, "provider": p.name, "model": p.model,
                                  "prompt_version": p.prompt_version, "cache_key": key,
                                  "request": summarise_request(request)}
        t0 = time.perf_counter()
        cached = self._cached(key, model)
        if cached is not None:
            await self._audit(record, t0, answer=cached, cached=True)
            return cached, Provenance(provider=p.name, model=p.model, prompt_version=p.prompt_version, cached=True)
        result: ProviderResult[A] | None = None
        try:
            deadline = self._deadline(remaining_s)
            try:
                async with asyncio.timeout(deadline.remaining_s()):
                    result = await getattr(p, method)(request, deadline)
            except TimeoutError:
                raise ProviderError(ErrorCode.DEADLINE_EXCEEDED,
                                    f"{p.name} gave no valid answer within {self.settings.timeout_s:g} s "
                                    "(or the request's deadline)") from None
        except ProviderError as exc:
            await self._audit(record, t0, error=exc)
            if self.fallback is None:
                raise
            log.warning("%s %s failed (%s); answering from the offline fallback", p.name, method, exc)
            return await self._fallback(method, request, exc, remaining_s)
        self.cache.put(key, result.answer.model_dump(mode="json"))
        await self._audit(record, t0, answer=result.answer, result=result)
        return result.answer, Provenance(provider=p.name, model=p.model, prompt_version=p.prompt_version)

    def _cached(self, key: str, model: type[A]) -> A | None:
        value = self.cache.get(key)
        if value is None:
            return None
        try:
            return model.model_validate(value)
        except ValidationError:  # written by an older schema: a miss
            log.warning("cache entry %s no longer validates as %s; asking again", key[:12], model.__name__)
            return None

    async def _fallback(self, method: str, request: WireModel, error: ProviderError,
                        remaining_s: float | None) -> tuple[Any, Provenance]:
        f = self.fallback
        assert f is not None
        t0 = time.perf_counter()
        deadline = Deadline.after(max(DEADLINE_MARGIN_S, remaining_s or self.settings.timeout_s))
        result = await getattr(f, method)(request, deadline)
        record = {"method": method, "provider": f.name, "model": f.model, "prompt_version": f.prompt_version,
                  "request": summarise_request(request), "fallback_used": True, "fallback_reason": error.code}
        await self._audit(record, t0, answer=result.answer, result=result)
        return result.answer, Provenance(provider=f.name, model=f.model, prompt_version=f.prompt_version,
                                         fallback_used=True, fallback_reason=error.code)

    async def _audit(self, record: dict[str, Any], t0: float, *, answer: WireModel | None = None,
                     result: ProviderResult[Any] | None = None, error: ProviderError | None = None,
                     cached: bool = False) -> None:
        if self.audit is None:
            return
        record = {**record, "latency_ms": round((time.perf_counter() - t0) * 1000, 2), "cached": cached}
        if answer is not None:
            record["answer"] = answer.model_dump(mode="json")
        if result is not None:
            record.update(usage=vars(result.usage), attempts=result.attempts, transcript=result.transcript)
        if error is not None:
            if error.partial is not None:
                record.update(usage=vars(error.partial.usage), attempts=error.partial.attempts,
                              transcript=error.partial.transcript)
            record["error"] = {"code": error.code, "message": error.message,
                               "details": dict(error.details)}
        await self.audit.write(record)
