"""Reasoning providers behind one :class:`Provider` protocol, chosen by name from a registry.

``offline`` reasons from the knowledge table; ``openai`` and ``ollama`` ask an LLM over HTTP.
Add one with ``@PROVIDERS.register("name")`` on a class taking ``(settings)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

from shared.errors import CodedError
from shared.messages import WireModel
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

class ProviderError(CodedError):
    """A provider could not answer, with its :class:`shared.errors.ErrorCode`. A ``"body"`` in
    ``details`` (the server's reply text) is kept apart as :attr:`server_body`: it goes neither on
    the wire nor in the audit log."""

    def __init__(self, code: str, message: str, *, details: dict[str, Any] | None = None) -> None:
        details = dict(details or {})
        #: The server's reply text, for debugging in process only.
        self.server_body: str = details.pop("body", "")
        super().__init__(code, message, details)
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
