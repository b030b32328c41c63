"""What the HTTP chat providers share: prompts, the repair round, retries with backoff.

A subclass says how a chat request body looks (:meth:`ChatProvider.request_body`) and how to read
the server's reply (:meth:`ChatProvider.read_reply`); everything else is here:

- the three reasoning calls render the versioned prompt templates and validate the answer
  (:func:`services.llm_reasoner.answers.parse_answer`); an invalid answer gets one repair round
  with the validation error fed back, then ``LLM_BAD_ANSWER``;
- HTTP: retries on 408/409/429/5xx and connection failures with exponential backoff and jitter,
  honouring ``Retry-After``, never sleeping past the deadline; 401/403 -> ``PERMISSION_DENIED``,
  other 4xx -> ``FAILED_PRECONDITION``; retries exhausted -> ``RESOURCE_EXHAUSTED`` (429) or
  ``UNAVAILABLE``; an error that names the answer format (:meth:`ChatProvider.refuses_format`) is
  not retried as it is. The caller bounds the whole call with ``asyncio.timeout`` (httpx timeouts are
  per socket operation).
"""

from __future__ import annotations

import abc
import asyncio
import base64
import email.utils
import itertools
import json
import logging
import random
import time
from dataclasses import dataclass, field
from typing import Any, TypeVar

import httpx

from services.llm_reasoner.answers import AnswerError, parse_answer, strict_json_schema
from services.llm_reasoner.localisation import region_summary
from services.llm_reasoner.prompts import load_prompts
from services.llm_reasoner.providers import Deadline, ProviderError, ProviderResult
from services.llm_reasoner.settings import ReasonerSettings
from shared.errors import ErrorCode
from shared.messages import WireModel
from shared.wire.reasoner import (
    LocaliseAnswer,
    LocaliseRequest,
    MatchAnswer,
    MatchRequest,
    TaskAnswer,
    TaskRequest,
)

log = logging.getLogger(__name__)
A = TypeVar("A", bound=WireModel)

RETRY_STATUSES = frozenset({408, 409, 429, 500, 502, 503, 504})


@dataclass
class Message:
    """A chat message in neutral form; ``images`` are PNG bytes (sent only with ``vision``)."""

    role: str
    content: str
    images: list[bytes] = field(default_factory=list)

    def for_transcript(self) -> dict[str, Any]:
        entry: dict[str, Any] = {"role": self.role, "content": self.content}
        if self.images:
            entry["images"] = [f"<png {len(i)} bytes>" for i in self.images]
        return entry


@dataclass
class ChatReply:
    text: str
    finish_reason: str = "stop"
    refusal: str | None = None
    prompt_tokens: int | None = None
    completion_tokens: int | None = None


def retry_after_s(value: str | None) -> float | None:
    """Seconds from a ``Retry-After`` header (delta seconds or an HTTP date), ``None`` if absent."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


class ChatProvider(abc.ABC):
    """Base of the HTTP providers; subclasses set ``name`` and implement the two hooks."""

    name = "chat"

    def __init__(self, settings: ReasonerSettings) -> None:
        self.settings = settings
        self.model = settings.resolved_model()
        self.base_url = settings.resolved_base_url()
        if not self.base_url:
            raise ValueError(f"{self.name}: AFT_LLM_BASE_URL is not set")
        self.prompts = load_prompts(settings.prompt_version)
        self.prompt_version = self.prompts.version
        self.client = httpx.AsyncClient(
            headers=self.headers(), limits=httpx.Limits(max_connections=16, max_keepalive_connections=8),
            timeout=httpx.Timeout(settings.timeout_s, connect=settings.connect_timeout_s))

    # ---- to implement -------------------------------------------------------------------------------

    def headers(self) -> dict[str, str]:
        return {}

    @abc.abstractmethod
    def request_body(self, messages: list[Message], schema_name: str,
                     schema: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        """``(path under base_url, JSON body)`` of one chat request."""

    @abc.abstractmethod
    def read_reply(self, data: Any) -> ChatReply:
        """The assistant's text and usage from the server's JSON; ``ValueError`` if malformed."""

    def refuses_format(self, status: int, body: str) -> bool:
        """Whether an error answer says the server does not support the requested answer format (then
        it is not retried as it is: the subclass asks differently)."""
        return False

    # ---- the three calls ----------------------------------------------------------------------------

    async def task(self, request: TaskRequest, deadline: Deadline) -> ProviderResult[TaskAnswer]:
        return await self._ask("task", request, TaskAnswer, deadline,
                               object_name=request.object_name, task_text=request.task_text)

    async def localise(self, request: LocaliseRequest, deadline: Deadline) -> ProviderResult[LocaliseAnswer]:
        regions = "\n".join(json.dumps(region_summary(r)) for r in request.regions)
        images = [r.crop_png for r in request.regions if r.crop_png] if self.settings.vision else []
        return await self._ask("localise", request, LocaliseAnswer, deadline, images=images,
                               object_name=request.object_name, task_text=request.task_text or "(not given)",
                               object_length_m=f"{request.object_length_m:.3f}", regions=regions,
                               part_names=", ".join(request.known_part_names) or "(any)")

    async def match(self, request: MatchRequest, deadline: Deadline) -> ProviderResult[MatchAnswer]:
        exemplars = "\n".join(json.dumps(e.model_dump(mode="json")) for e in request.exemplars)
        return await self._ask("match", request, MatchAnswer, deadline, object_name=request.object_name,
                               task_text=request.task_text, exemplars=exemplars,
                               query_parts=", ".join(request.query_parts) or "(not given: use its usual parts)")

    async def aclose(self) -> None:
        await self.client.aclose()

    # ---- conversation -------------------------------------------------------------------------------

    async def _ask(self, method: str, request: WireModel, model: type[A], deadline: Deadline, *,
                   images: list[bytes] | None = None, **variables: str) -> ProviderResult[A]:
        schema = strict_json_schema(model)
        rendered = self.prompts[method].render(schema=json.dumps(schema), **variables)
        messages = [Message(m["role"], m["content"]) for m in rendered]
        if images:
            messages[-1].images = list(images)
        result: ProviderResult[A] = ProviderResult(answer=None)  # type: ignore[arg-type]
        result.transcript.extend(m.for_transcript() for m in messages)
        try:
            return await self._converse(method, request, model, messages, schema, deadline, result)
        except ProviderError as exc:
            exc.partial = result
            raise

    async def _converse(self, method: str, request: WireModel, model: type[A], messages: list[Message],
                        schema: dict[str, Any], deadline: Deadline, result: ProviderResult[A]) -> ProviderResult[A]:
        """The first answer and, if it is invalid, one repair round."""
        error: AnswerError | None = None
        for round_ in range(2):
            reply = await self._complete(messages, f"{method}_answer", schema, deadline, result)
            result.transcript.append({"role": "assistant", "content": reply.text,
                                      "finish_reason": reply.finish_reason})
            try:
                if reply.refusal:
                    raise AnswerError(f"the model refused: {reply.refusal}")
                if reply.finish_reason == "length":
                    raise AnswerError("the answer was cut off at the token limit; answer more briefly")
                result.answer = parse_answer(reply.text, model, method, request)
                return result
            except AnswerError as exc:
                error = exc
                log.info("%s %s: invalid answer (round %d): %s", self.name, method, round_, exc.message)
                if round_ == 1:
                    break
                repair = self.prompts["repair"].render(error=exc.message)
                messages = [*messages, Message("assistant", reply.text),
                            *(Message(m["role"], m["content"]) for m in repair)]
                result.transcript.extend(m.for_transcript() for m in messages[-len(repair):])
        reason = "" if error is None else error.message
        raise ProviderError(ErrorCode.LLM_BAD_ANSWER, f"{self.name} answer to {method} still invalid after a "
                            f"repair round: {reason}", details={"error": reason})

    async def _complete(self, messages: list[Message], schema_name: str, schema: dict[str, Any],
                        deadline: Deadline, result: ProviderResult[Any]) -> ChatReply:
        path, body = self.request_body(messages, schema_name, schema)
        data = await self._post(path, body, deadline, result)
        try:
            reply = self.read_reply(data)
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise ProviderError(ErrorCode.UNAVAILABLE, f"{self.name}: unreadable reply from the server: {exc!r}",
                                details={"body": str(data)[:500]}) from None
        result.usage.add(reply.prompt_tokens, reply.completion_tokens)
        return reply

    # ---- HTTP ---------------------------------------------------------------------------------------

    async def _post(self, path: str, body: dict[str, Any], deadline: Deadline, result: ProviderResult[Any]) -> Any:
        url = f"{self.base_url}/{path.lstrip('/')}"
        s = self.settings
        for attempt in itertools.count():
            result.attempts += 1
            wait_s: float | None = None
            try:
                timeout = httpx.Timeout(max(0.01, min(s.timeout_s, deadline.remaining_s())),
                                        connect=s.connect_timeout_s)
                resp = await self.client.post(url, json=body, timeout=timeout)
            except httpx.HTTPError as exc:  # connect / read failures: retryable
                error = ProviderError(ErrorCode.UNAVAILABLE,
                                      f"{self.name}: {type(exc).__name__} talking to {url}: {exc}")
            else:
                if resp.status_code == 200:
                    try:
                        return resp.json()
                    except ValueError:
                        raise ProviderError(ErrorCode.UNAVAILABLE, f"{self.name}: the server's reply is not JSON",
                                            details={"body": resp.text[:500]}) from None
                details = {"status": resp.status_code, "body": resp.text[:500], "url": url}
                if self.refuses_format(resp.status_code, resp.text):
                    raise ProviderError(ErrorCode.FAILED_PRECONDITION, f"{self.name}: {resp.status_code} from {url}: "
                                        f"the server refuses the answer format: {resp.text[:200]}",
                                        details={**details, "format_refused": True})
                if resp.status_code in (401, 403):
                    raise ProviderError(ErrorCode.PERMISSION_DENIED, f"{self.name}: {resp.status_code} from "
                                        f"{url} (check AFT_LLM_API_KEY)", details=details)
                if resp.status_code not in RETRY_STATUSES:
                    raise ProviderError(ErrorCode.FAILED_PRECONDITION, f"{self.name}: {resp.status_code} from "
                                        f"{url}: {resp.text[:200]}", details=details)
                code = ErrorCode.RESOURCE_EXHAUSTED if resp.status_code == 429 else ErrorCode.UNAVAILABLE
                error = ProviderError(code, f"{self.name}: {resp.status_code} from {url}", details=details)
                wait_s = retry_after_s(resp.headers.get("retry-after"))
            if attempt == s.max_retries:
                error.details["attempts"] = attempt + 1
                raise error
            if wait_s is None:
                cap = min(s.max_backoff_s, s.backoff_s * 2 ** attempt)
                wait_s = cap / 2 + random.uniform(0, cap / 2)
            if wait_s >= deadline.remaining_s():
                error.details.update(attempts=attempt + 1, retry_after_s=wait_s)
                raise ProviderError(error.code, f"{error.message}; waiting {wait_s:.2f} s to retry would pass the "
                                    "deadline", details=error.details)
            log.info("%s: %s; retry %d in %.2f s", self.name, error.message, attempt + 1, wait_s)
            await asyncio.sleep(wait_s)
