"""The bridge's event log: every transition, numbered, kept briefly and queued for the stream."""

from __future__ import annotations

import asyncio
import collections
import logging
import time

from shared.wire.bridge import BridgeEvent

log = logging.getLogger(__name__)


class EventLog:
    """Numbers events, keeps the last ``keep`` of them and queues them for publishing (the oldest
    queued event is dropped, and counted, if nobody drains the queue)."""

    def __init__(self, keep: int = 512, queue_size: int = 1024) -> None:
        self.history: collections.deque[BridgeEvent] = collections.deque(maxlen=keep)
        self.queue: asyncio.Queue[BridgeEvent] = asyncio.Queue(maxsize=queue_size)
        self.handover_id = ""
        self.count = 0
        self.dropped = 0

    def emit(self, kind: str, message: str = "", *, node: str = "", status: str = "",
             details: dict[str, str] | None = None) -> BridgeEvent:
        event = BridgeEvent(seq=self.count, t_ns=time.time_ns(), kind=kind, handover_id=self.handover_id,
                            node=node, status=status, message=message, details=details or {})
        self.count += 1
        self.history.append(event)
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(event)
        log.info("event %s %s %s %s", kind, node, status, message)
        return event

    def of(self, handover_id: str) -> list[BridgeEvent]:
        """The kept events of one handover."""
        return [e for e in self.history if e.handover_id == handover_id]
