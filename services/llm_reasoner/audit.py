"""The audit log: one JSON line per reasoning call (prompt, answer, latency, token usage)."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


class AuditLog:
    """Appends records to ``path`` (created with its folder); writes run in a worker thread.

    The audit never takes the service down: a path that cannot be written is reported once and
    the records are dropped (``failed`` says so)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.failed = False
        self._lock = threading.Lock()

    def _append(self, line: str) -> None:
        with self._lock:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a", encoding="utf-8") as f:
                f.write(line + "\n")

    async def write(self, record: dict[str, Any]) -> None:
        line = json.dumps({"ts": time.time(), **record}, default=str, ensure_ascii=False)
        try:
            await asyncio.to_thread(self._append, line)
        except OSError as exc:
            if not self.failed:
                log.warning("cannot append to the audit log %s (%s); audit records are dropped", self.path, exc)
            self.failed = True
        else:
            self.failed = False


def read_audit(path: Path) -> list[dict[str, Any]]:
    """Every record of an audit log (for tests and inspection)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
