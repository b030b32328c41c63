"""The llm-reasoner service process: decode, call the reasoner, encode."""

from __future__ import annotations

import logging

from services.llm_reasoner.reasoner import Reasoner
from services.llm_reasoner.settings import ReasonerSettings
from shared.bus import RequestContext
from shared.service import Service, handles
from shared.wire.reasoner import (
    LocaliseReply,
    LocaliseRequest,
    MatchReply,
    MatchRequest,
    TaskReply,
    TaskRequest,
)

log = logging.getLogger(__name__)


class ReasonerService(Service):
    """LLM reasoner: task reasoning, part localisation, exemplar retrieval and part matching."""

    name = "llm-reasoner"
    settings_model = ReasonerSettings
    reasoner: Reasoner | None = None

    async def setup(self) -> None:
        assert isinstance(self.settings, ReasonerSettings)
        self.reasoner = Reasoner.from_settings(self.settings)
        try:
            await self.reasoner.warm_up()
        except Exception:  # a warm-up must never keep the service from serving
            log.warning("warm-up failed; the first request will be slower", exc_info=True)

    async def teardown(self) -> None:
        if self.reasoner is not None:
            await self.reasoner.aclose()

    def health_details(self) -> dict[str, str]:
        r = self.reasoner
        if r is None:  # health is served while setup still runs
            return {}
        return {"provider": r.primary.name, "model": r.primary.model, "prompt_version": r.primary.prompt_version,
                "fallback": r.fallback.name if r.fallback else "none", "cached_answers": str(len(r.cache))}

    @property
    def _reasoner(self) -> Reasoner:
        assert self.reasoner is not None, "handlers are declared after setup"
        return self.reasoner

    @handles("task")
    async def task(self, request: TaskRequest, ctx: RequestContext) -> TaskReply:
        return await self._reasoner.task(request, ctx.meta.remaining_s())

    @handles("localise")
    async def localise(self, request: LocaliseRequest, ctx: RequestContext) -> LocaliseReply:
        return await self._reasoner.localise(request, ctx.meta.remaining_s())

    @handles("match")
    async def match(self, request: MatchRequest, ctx: RequestContext) -> MatchReply:
        return await self._reasoner.match(request, ctx.meta.remaining_s())

