"""A real HTTP server on 127.0.0.1 that speaks the OpenAI chat-completions and Ollama /api/chat
APIs with scripted answers: valid, malformed, 429 with Retry-After, 5xx, stalls."""

from __future__ import annotations

import json
import threading
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass
class Scripted:
    """One scripted HTTP response."""

    status: int = 200
    body: Any = None  #: dict/list -> JSON; str/bytes -> sent as is
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0  #: stall this long before answering (released early at shutdown)


@dataclass
class Received:
    path: str
    headers: dict[str, str]
    body: Any


def openai_answer(content: str, *, finish_reason: str = "stop", prompt_tokens: int = 120,
                  completion_tokens: int = 40) -> Scripted:
    return Scripted(body={
        "id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": "test-model",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content},
                     "finish_reason": finish_reason}],
        "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                  "total_tokens": prompt_tokens + completion_tokens}})


def ollama_answer(content: str, *, done_reason: str = "stop", prompt_tokens: int = 120,
                  completion_tokens: int = 40) -> Scripted:
    return Scripted(body={
        "model": "test-model", "created_at": "2026-01-01T00:00:00Z",
        "message": {"role": "assistant", "content": content}, "done": True, "done_reason": done_reason,
        "total_duration": 1000, "prompt_eval_count": prompt_tokens, "eval_count": completion_tokens})


def answer_for(provider: str, content: str | dict, **kw: Any) -> Scripted:
    text = content if isinstance(content, str) else json.dumps(content)
    return (openai_answer if provider == "openai" else ollama_answer)(text, **kw)


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:  # keep test output clean
        pass

    def do_POST(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(length)
        try:
            body = json.loads(raw)
        except ValueError:
            body = raw
        fake = self.server.fake
        with fake.lock:
            fake.received.append(Received(self.path, {k.lower(): v for k, v in self.headers.items()}, body))
            item = fake.script.popleft() if fake.script else Scripted(500, {"error": {"message": "script empty"}})
        if item.delay_s:
            fake.release.wait(item.delay_s)
        payload = item.body
        data = (json.dumps(payload).encode() if isinstance(payload, dict | list)
                else payload.encode() if isinstance(payload, str) else payload or b"")
        try:
            self.send_response(item.status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            for k, v in item.headers.items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)
        except OSError:  # the client gave up (deadline) and closed the socket
            pass


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    fake: FakeLLMServer

    def handle_error(self, request: Any, client_address: Any) -> None:
        pass


class FakeLLMServer:
    """``with FakeLLMServer() as srv: srv.push(...); ... srv.received``."""

    def __init__(self) -> None:
        self.script: deque[Scripted] = deque()
        self.received: list[Received] = []
        self.lock = threading.Lock()
        self.release = threading.Event()
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.fake = self
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                        daemon=True)

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    def base_url(self, provider: str) -> str:
        root = f"http://127.0.0.1:{self.port}"
        return f"{root}/v1" if provider == "openai" else root

    def push(self, *items: Scripted) -> None:
        with self.lock:
            self.script.extend(items)

    def __enter__(self) -> FakeLLMServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release.set()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)
