"""eval toh's stack starts every service through its own lifecycle (``Service.run``), in order, and
stops them all; a service that cannot start ends the run with its own error."""

from __future__ import annotations

import pytest

from cli.evaluation.toh import serving
from shared.service import Service
from shared.settings import BusSettings


class Probe(Service):
    """Records its lifecycle; ``fail`` makes its setup raise."""

    name = "probe"

    def __init__(self, label: str, events: list[str], fail: bool = False) -> None:
        super().__init__(BusSettings(mode="peer", connect=[], listen=[]))
        self.label, self.events, self.fail = label, events, fail

    async def setup(self) -> None:
        assert self.bus is not None  # its own session, opened by Service.run before setup
        self.events.append(f"setup {self.label}")
        if self.fail:
            raise RuntimeError(f"{self.label}: no weights")

    async def teardown(self) -> None:
        self.events.append(f"teardown {self.label}")


async def test_services_start_in_order_through_run_and_all_stop():
    events: list[str] = []
    first, second = Probe("first", events), Probe("second", events)
    async with serving([first, second]):
        assert first.status == second.status == "ok"
        assert [ep.key for ep in first.bus.endpoints.values()] == ["aft/r1/probe/rpc/health"]  # run declared it
        assert events == ["setup first", "setup second"]
    assert sorted(events[2:]) == ["teardown first", "teardown second"]
    assert first.bus is None and second.bus is None


async def test_a_service_that_cannot_start_raises_its_error_and_the_started_ones_stop():
    events: list[str] = []
    started, broken, never = Probe("started", events), Probe("broken", events, fail=True), Probe("never", events)
    with pytest.raises(RuntimeError, match="broken: no weights"):
        async with serving([started, broken, never]):
            pytest.fail("the block ran with a service down")
    assert "setup never" not in events and "teardown started" in events and started.bus is None
