"""The ``ollama`` provider: Ollama's native ``/api/chat`` with ``format`` = the answer's JSON
schema (structured outputs) and ``stream: false``."""

from __future__ import annotations

from typing import Any

from services.llm_reasoner.providers import PROVIDERS
from services.llm_reasoner.providers.chat import ChatProvider, ChatReply, Message, b64


@PROVIDERS.register("ollama")
class OllamaProvider(ChatProvider):
    name = "ollama"

    def request_body(self, messages: list[Message], schema_name: str,
                     schema: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        body = {
            "model": self.model,
            "messages": [{"role": m.role, "content": m.content, **({"images": [b64(i) for i in m.images]}
                                                                    if m.images else {})} for m in messages],
            "stream": False,
            "format": schema,
            "options": {"temperature": self.settings.temperature, "num_predict": self.settings.max_tokens},
        }
        return "api/chat", body

    def read_reply(self, data: Any) -> ChatReply:
        if not data.get("done", True):
            raise ValueError("the reply is not complete (done is false)")
        return ChatReply(text=data["message"]["content"] or "", finish_reason=data.get("done_reason") or "stop",
                         prompt_tokens=data.get("prompt_eval_count"), completion_tokens=data.get("eval_count"))
