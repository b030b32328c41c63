"""Staleness: of the commander of the current motion (:class:`Watchdog`) and of the offboard
services motion depends on (:class:`ServiceWatch`, fed by liveliness). Pure state, no I/O."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Literal


class Watchdog:
    """Motion may continue only while its commander keeps feeding: ``feed`` at least every
    ``timeout_s`` (the tree on every tick, the planner with heartbeats or new commands)."""

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self._clock = clock
        self.commander: str | None = None
        self._last_s = 0.0

    def arm(self, commander: str) -> None:
        """Watch ``commander`` from now on (this counts as a feed)."""
        self.commander = commander
        self._last_s = self._clock()

    def disarm(self) -> None:
        self.commander = None

    def feed(self, commander: str) -> bool:
        """Record a sign of life; only the armed commander's count. Returns whether it counted."""
        if commander != self.commander:
            return False
        self._last_s = self._clock()
        return True

    def stale(self) -> str | None:
        """Why motion must stop now, or ``None`` while the commander is fresh (or none is armed)."""
        if self.commander is None:
            return None
        age = self._clock() - self._last_s
        if age > self.timeout_s:
            return f"commands from {self.commander} stale for {age:.2f} s (limit {self.timeout_s:g} s)"
        return None


class ServiceWatch:
    """Which watched services are gone. A service is *gone* once every instance seen alive has left;
    one never seen is not an outage (the bridge also runs alone)."""

    def __init__(self, services: Iterable[str]) -> None:
        self.services = frozenset(services)
        self._instances: dict[str, set[str]] = {}

    def update(self, alive: bool, service: str, instance: str) -> Literal["gone", "back"] | None:
        """Apply one liveliness change; returns ``gone``/``back`` when the service's presence flips."""
        if service not in self.services:
            return None
        seen = service in self._instances
        instances = self._instances.setdefault(service, set())
        before = bool(instances)
        (instances.add if alive else instances.discard)(instance)
        after = bool(instances)
        if before and not after:
            return "gone"
        if after and not before and seen:
            return "back"
        return None

    @property
    def gone(self) -> list[str]:
        return sorted(s for s, instances in self._instances.items() if not instances)
