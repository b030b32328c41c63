"""An OpenAI-compatible chat server process that behaves like llama.cpp's and vLLM's, with replayed
answers instead of a model: ``python -m tests.llm_reasoner.openai_server --flavour llama.cpp
--answers FILE --log FILE`` prints ``listening on <port>`` once it serves on 127.0.0.1.

What each flavour does with a ``POST /v1/chat/completions``, as those servers do:

- ``response_format``: ``vllm`` takes ``json_schema`` (it needs ``json_schema.schema``, a 400
  ``BadRequestError`` otherwise), ``json_object`` and ``text``, and answers any other type with a 400
  naming it. ``llama.cpp`` is the server before it learnt ``json_schema`` (llama.cpp before PR 9527,
  ik_llama.cpp until 2025-09): ``json_object`` (optionally with a ``schema``) and ``text`` only;
  anything else is a 500 ``server_error`` "response_format type must be one of "text" or
  "json_object", but got: json_schema".
- Streaming is off unless the request says ``stream: true``; then the answer comes as server-sent
  events (``data: {chunk}`` lines, then ``data: [DONE]``), as both servers send it.
- A body that is not JSON, or has no ``messages``, is a 400 (vLLM) or a 500 (llama.cpp).
- ``GET /health`` and ``GET /v1/models`` answer as the servers do.

The answer is the first entry of the ``--answers`` JSON list ``[[marker, content], ...]`` whose marker
occurs in the last user message (entries are used once each); none left: "I cannot help with that."
Every request is appended to ``--log`` as one JSON line ``{"path", "body"}``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

FLAVOURS = ("llama.cpp", "vllm")


class Handler(BaseHTTPRequestHandler):
    server: Server

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def _send(self, status: int, body: Any, content_type: str = "application/json") -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _error(self, status: int, message: str) -> None:
        if self.server.flavour == "vllm":
            self._send(status, {"object": "error", "message": message, "type": "BadRequestError", "param": None,
                                "code": status})
        else:
            self._send(status, {"error": {"code": status, "message": message,
                                          "type": "server_error" if status >= 500 else "invalid_request_error"}})

    def do_GET(self) -> None:
        if self.path == "/health":
            self._send(200, {"status": "ok"})
        elif self.path == "/v1/models":
            self._send(200, {"object": "list", "data": [{"id": "replay", "object": "model", "owned_by": "test"}]})
        else:
            self._error(404, f"File Not Found: {self.path}")

    def do_POST(self) -> None:
        raw = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        try:
            body = json.loads(raw)
        except ValueError:
            body = None
        self.server.record(self.path, body)
        if self.path != "/v1/chat/completions":
            return self._error(404, f"File Not Found: {self.path}")
        bad_request = 400 if self.server.flavour == "vllm" else 500
        if not isinstance(body, dict) or not isinstance(body.get("messages"), list) or not body["messages"]:
            return self._error(bad_request, "messages: a non-empty list of messages is required")
        refusal = self.server.format_refusal(body.get("response_format"))
        if refusal is not None:
            return self._error(*refusal)
        content = self.server.answer(body["messages"])
        if body.get("stream"):
            return self._stream(content)
        self._send(200, {"id": "chatcmpl-replay", "object": "chat.completion", "created": int(time.time()),
                         "model": body.get("model", "replay"),
                         "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                                      "finish_reason": "stop"}],
                         "usage": {"prompt_tokens": len(raw) // 4, "completion_tokens": len(content) // 4,
                                   "total_tokens": (len(raw) + len(content)) // 4}})

    def _stream(self, content: str) -> None:
        chunks = [content[i:i + 16] for i in range(0, len(content), 16)]
        events = [{"id": "chatcmpl-replay", "object": "chat.completion.chunk",
                   "choices": [{"index": 0, "delta": {"content": c}, "finish_reason": None}]} for c in chunks]
        events.append({"id": "chatcmpl-replay", "object": "chat.completion.chunk",
                       "choices": [{"index": 0, "delta": {}, "finish_reason": "stop"}]})
        data = b"".join(f"data: {json.dumps(e)}\n\n".encode() for e in events) + b"data: [DONE]\n\n"
        self._send(200, data, "text/event-stream")


class Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, flavour: str, answers: list[list[str]], log_path: Path) -> None:
        super().__init__(("127.0.0.1", 0), Handler)
        self.flavour = flavour
        self.answers = answers
        self.log_path = log_path
        self.lock = threading.Lock()

    def record(self, path: str, body: Any) -> None:
        with self.lock, self.log_path.open("a") as f:
            f.write(json.dumps({"path": path, "body": body}) + "\n")

    def format_refusal(self, fmt: Any) -> tuple[int, str] | None:
        """``(status, message)`` where this flavour refuses the ``response_format``, else ``None``."""
        if fmt is None:
            return None
        kind = fmt.get("type") if isinstance(fmt, dict) else None
        if self.flavour == "llama.cpp":
            if kind in ("text", "json_object"):
                return None
            return 500, f'response_format type must be one of "text" or "json_object", but got: {kind}'
        if kind in ("text", "json_object"):
            return None
        if kind == "json_schema":
            spec = fmt.get("json_schema")
            if not isinstance(spec, dict) or not isinstance(spec.get("schema"), dict):
                return 400, "response_format.json_schema.schema: a JSON schema object is required"
            return None
        return 400, f"response_format type {kind!r} is not supported; use text, json_object or json_schema"

    def answer(self, messages: list[Any]) -> str:
        last_user = next((m.get("content") for m in reversed(messages) if isinstance(m, dict)
                          and m.get("role") == "user"), "")
        text = last_user if isinstance(last_user, str) else json.dumps(last_user)
        with self.lock:
            for k, (marker, content) in enumerate(self.answers):
                if marker in text:
                    del self.answers[k]
                    return content
        return "I cannot help with that."


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flavour", choices=FLAVOURS, required=True)
    parser.add_argument("--answers", type=Path, required=True, help="JSON list of [marker, content]")
    parser.add_argument("--log", type=Path, required=True, help="requests, one JSON line each")
    args = parser.parse_args(argv)
    server = Server(args.flavour, json.loads(args.answers.read_text()), args.log)
    print(f"listening on {server.server_address[1]}", flush=True)
    server.serve_forever(poll_interval=0.1)


if __name__ == "__main__":
    main()
