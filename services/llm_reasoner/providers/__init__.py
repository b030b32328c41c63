"""Reasoning providers behind one :class:`Provider` protocol, chosen by name from a registry.

``offline`` reasons from the knowledge table; ``openai`` and ``ollama`` ask an LLM over HTTP.
Add one with ``@PROVIDERS.register("name")`` on a class taking ``(settings)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

from shared.messages import RETRYABLE_CODES, WireModel
from shared.registry import Registry
from shared.wire.reasoner import (
    LocaliseAnswer,
    LocaliseRequest,
    MatchAnswer,
    MatchRequest,
    TaskAnswer,
    TaskRequest,
)

if TYPE_CHECKING:
    from services.llm_reasoner.settings import ReasonerSettings

A = TypeVar("A", bound=WireModel)

#: Domain error code: the LLM's answer stayed invalid after the repair round.
BAD_ANSWER = "LLM_BAD_ANSWER"


class ProviderError(Exception):
    """A provider could not answer; ``code`` is an ``ErrorCode`` or a domain code."""

    def __init__(self, code: str, message: str, *, details: dict[str, Any] | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.retryable = code in RETRYABLE_CODES
        self.details = details or {}
        #: What had happened before the failure (transcript, usage, attempts), for the audit log.
        self.partial: ProviderResult[Any] | None = None


@dataclass(frozen=True)
class Deadline:
    """An absolute deadline on the monotonic clock."""

    at: float

    @classmethod
    def after(cls, seconds: float) -> Deadline:
        return cls(time.monotonic() + seconds)

    def remaining_s(self) -> float:
        return self.at - time.monotonic()


@dataclass
class Usage:
    """Token counts summed over every HTTP exchange of one answer."""

    prompt_tokens: int = 0
    completion_tokens: int = 0

    def add(self, prompt: int | None, completion: int | None) -> None:
        self.prompt_tokens += int(prompt or 0)
        self.completion_tokens += int(completion or 0)


@dataclass
class ProviderResult(Generic[A]):
    """An answer and how it came about (for the audit log)."""

    answer: A
    usage: Usage = field(default_factory=Usage)
    #: HTTP attempts made (0 for the offline provider).
    attempts: int = 0
    #: The conversation: messages sent and raw answers received.
    transcript: list[dict[str, Any]] = field(default_factory=list)


class Provider(Protocol):
    """What the service needs of a reasoner. ``match`` receives the exemplars already resolved."""

    name: str
    #: Model identity for the cache key and the replies (offline: the knowledge table's hash).
    model: str
    #: Prompt template version (offline: ``"table"``).
    prompt_version: str

    async def task(self, request: TaskRequest, deadline: Deadline) -> ProviderResult[TaskAnswer]: ...

    async def localise(self, request: LocaliseRequest, deadline: Deadline) -> ProviderResult[LocaliseAnswer]: ...

    async def match(self, request: MatchRequest, deadline: Deadline) -> ProviderResult[MatchAnswer]: ...

    async def aclose(self) -> None: ...


ProviderFactory = Callable[["ReasonerSettings"], Provider]
#: The providers by name; the built-in ones are imported on first use so ``offline`` never imports httpx.
PROVIDERS: Registry[ProviderFactory] = Registry("LLM provider", builtin={
    "offline": "services.llm_reasoner.providers.offline",
    "openai": "services.llm_reasoner.providers.openai",
    "ollama": "services.llm_reasoner.providers.ollama"})


def make_provider(name: str, settings: ReasonerSettings) -> Provider:
    """Build the provider registered as ``name``; an unknown name raises
    :class:`~shared.registry.UnknownName` (``UNKNOWN_LLM_PROVIDER``) naming the known ones."""
    return PROVIDERS.get(name)(settings)
