"""The ``openai`` provider: any OpenAI-compatible ``/v1/chat/completions`` server (OpenAI, vLLM,
llama.cpp server, LM Studio, Ollama's ``/v1``).

``AFT_LLM_RESPONSE_FORMAT=json_schema`` asks for strict structured outputs; a server that refuses
the format with an error naming it (vLLM and OpenAI answer 400; llama.cpp's server before it knew
``json_schema`` answers 500 ``response_format type must be one of "text" or "json_object"``) is
asked again, once, in JSON mode (``json_object``) and, failing that, with no ``response_format``;
the prompt carries the schema in every case and the answer is validated here. Streaming is off
(``stream: false``): one JSON reply per request.
"""

from __future__ import annotations

import logging
from typing import Any

from services.llm_reasoner.providers import PROVIDERS, Deadline, ProviderError, ProviderResult
from services.llm_reasoner.providers.chat import ChatProvider, ChatReply, Message, b64
from services.llm_reasoner.settings import ReasonerSettings

log = logging.getLogger(__name__)

#: What to try next when a server refuses a ``response_format``.
_DOWNGRADE = {"json_schema": "json_object", "json_object": "none"}


@PROVIDERS.register("openai")
class OpenAIProvider(ChatProvider):
    name = "openai"

    def __init__(self, settings: ReasonerSettings) -> None:
        super().__init__(settings)
        self.response_format = settings.response_format

    def headers(self) -> dict[str, str]:
        key = self.settings.resolved_api_key()
        return {"Authorization": f"Bearer {key}"} if key else {}

    def request_body(self, messages: list[Message], schema_name: str,
                     schema: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        body: dict[str, Any] = {
            "model": self.model,
            "messages": [self._message(m) for m in messages],
            "temperature": self.settings.temperature,
            "max_tokens": self.settings.max_tokens,
            "stream": False,
        }
        if self.response_format == "json_schema":
            body["response_format"] = {"type": "json_schema",
                                       "json_schema": {"name": schema_name, "schema": schema, "strict": True}}
        elif self.response_format == "json_object":
            body["response_format"] = {"type": "json_object"}
        return "chat/completions", body

    @staticmethod
    def _message(m: Message) -> dict[str, Any]:
        if not m.images:
            return {"role": m.role, "content": m.content}
        parts: list[dict[str, Any]] = [{"type": "text", "text": m.content}]
        parts += [{"type": "image_url", "image_url": {"url": f"data:image/png;base64,{b64(i)}"}} for i in m.images]
        return {"role": m.role, "content": parts}

    def read_reply(self, data: Any) -> ChatReply:
        choice = data["choices"][0]
        message = choice["message"]
        usage = data.get("usage") or {}
        return ChatReply(text=message.get("content") or "", finish_reason=choice.get("finish_reason") or "stop",
                         refusal=message.get("refusal"), prompt_tokens=usage.get("prompt_tokens"),
                         completion_tokens=usage.get("completion_tokens"))

    def refuses_format(self, status: int, body: str) -> bool:
        return (self.response_format in _DOWNGRADE and status >= 400 and status not in (401, 403, 408, 429)
                and ("response_format" in body or self.response_format in body))

    async def _complete(self, messages: list[Message], schema_name: str, schema: dict[str, Any],
                        deadline: Deadline, result: ProviderResult[Any]) -> ChatReply:
        while True:
            try:
                return await super()._complete(messages, schema_name, schema, deadline, result)
            except ProviderError as exc:
                if not exc.details.get("format_refused") or self.response_format not in _DOWNGRADE:
                    raise
                log.warning("openai: %s refuses response_format %s; using %s from now on", self.base_url,
                            self.response_format, _DOWNGRADE[self.response_format])
                self.response_format = _DOWNGRADE[self.response_format]
