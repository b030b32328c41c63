"""``faults``: the fault suite. Bounded, loopback only.

Each scenario runs load on a private stack (a router and service processes), injects one fault,
and accounts for every call it issued: a reply, or a coded error (``code`` of a :class:`BusError`).
Anything else (a call that never finished, an exception without a code) is *lost*; the target is
none. Scenarios: kill -9 and restart a service, pause it (SIGSTOP/SIGCONT), kill and restart the
router, a slow consumer of a reliable stream, oversize and malformed requests.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from shared.settings import free_port

#: The scenario's service: cheap to start, answers in milliseconds (its handlers still do real work).
SERVICE, METHOD = "llm-reasoner", "task"


@dataclass
class Outcome:
    scenario: str
    issued: int = 0
    replies: int = 0
    errors: Counter[str] = field(default_factory=Counter)
    lost: int = 0
    notes: list[str] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "issued": self.issued, "replies": self.replies,
                "coded_errors": dict(self.errors), "lost": self.lost, "notes": self.notes}


async def _load(bus, outcome: Outcome, stop: asyncio.Event, make: Callable[[int], Any], rate_rps: float,
                timeout_s: float, max_calls: int) -> None:
    """Issue calls at ``rate_rps`` until ``stop`` (or ``max_calls``); account for each."""
    from shared.bus import BusError
    from shared.channels import rpc

    channel = rpc(SERVICE, METHOD)
    tasks: list[asyncio.Task[None]] = []

    async def one(i: int) -> None:
        try:
            await bus.call(channel, make(i), timeout_s=timeout_s)
            outcome.replies += 1
        except BusError as exc:
            outcome.errors[str(exc.code)] += 1

    i = 0
    while not stop.is_set() and i < max_calls:
        tasks.append(asyncio.create_task(one(i)))
        outcome.issued += 1
        i += 1
        await asyncio.sleep(1 / rate_rps)
    if tasks:
        _, pending = await asyncio.wait(tasks, timeout=timeout_s + 5)
        outcome.lost += len(pending)
        for task in pending:
            task.cancel()
        outcome.lost += sum(1 for t in tasks if t.done() and not t.cancelled() and t.exception() is not None)


async def _wait_serving(bus, timeout_s: float = 60.0) -> bool:
    from shared.bus import BusError
    from shared.channels import health
    from shared.wire.common import HealthRequest

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if (await bus.call(health(SERVICE), HealthRequest(), timeout_s=1.0)).status == "ok":
                return True
        except BusError:
            await asyncio.sleep(0.2)
    return False


async def _with_stack(name: str, fault: Callable[[Any, Any, Outcome], Awaitable[None]], *,
                      load_s: float, rate_rps: float) -> Outcome:
    from cli.stack import LocalStack, open_client
    from cli.synthetic import reasoner_task

    outcome = Outcome(name)
    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}", services=(SERVICE,), env={"AFT_LOG_LEVEL": "ERROR"})
    stack.start()
    try:
        async with await open_client(stack.endpoint, wait_s=60.0) as bus:
            if not await _wait_serving(bus):
                outcome.notes.append("service never became healthy")
                outcome.lost = -1
                return outcome
            stop = asyncio.Event()
            load = asyncio.create_task(_load(bus, outcome, stop, reasoner_task(), rate_rps, 2.0,
                                             int(rate_rps * (load_s + 30))))
            await asyncio.sleep(load_s / 3)
            await fault(stack, bus, outcome)
            await asyncio.sleep(load_s / 3)
            stop.set()
            await load
            recovered = await _wait_serving(bus, 30)
            outcome.notes.append("served again after the fault" if recovered else "did NOT recover")
            if not recovered:
                outcome.lost += 1
    finally:
        stack.stop()
    return outcome


async def kill_restart_service(stack, bus, outcome: Outcome) -> None:
    stack.signal(SERVICE, signal.SIGKILL)
    await asyncio.sleep(0.5)
    stack.restart(SERVICE)


async def pause_service(stack, bus, outcome: Outcome) -> None:
    stack.signal(SERVICE, signal.SIGSTOP)
    await asyncio.sleep(2.5)
    stack.signal(SERVICE, signal.SIGCONT)


async def kill_restart_router(stack, bus, outcome: Outcome) -> None:
    stack.signal("router", signal.SIGKILL)
    await asyncio.sleep(1.0)
    stack.restart("router")


async def bad_messages(stack, bus, outcome: Outcome) -> None:
    """Malformed and oversize requests in the middle of the load: each gets a coded error."""
    from shared.bus import BusError
    from shared.channels import rpc

    key = rpc(SERVICE, METHOD).key(bus.robot)
    for payload in (b"\xc1 not msgpack", b"\x81\xa6schema\xa1x", os.urandom(2_000_000)):
        outcome.issued += 1
        try:
            await bus.request_raw(key, payload, 2.0)
            outcome.notes.append("a bad request was answered as if valid")
            outcome.lost += 1
        except BusError as exc:
            outcome.errors[str(exc.code)] += 1


async def slow_consumer(outcome: Outcome, n: int = 300) -> Outcome:
    """A reliable stream into a consumer slower than the producer: every sample is delivered or
    counted as dropped by the bounded queue, never silently lost."""
    from shared.bus import Bus
    from shared.channels import StreamChannel
    from shared.settings import BusSettings
    from shared.wire.common import Echo

    channel = StreamChannel("bench", "slow", Echo, "fault-suite stream", queue_size=16)
    ep = f"tcp/127.0.0.1:{free_port()}"
    async with (await Bus.open(BusSettings(mode="router", listen=[ep]), "router"),
                await Bus.open(BusSettings(connect=[ep]), "sub") as sub_bus,
                await Bus.open(BusSettings(connect=[ep]), "pub") as pub_bus):
        sub = sub_bus.subscribe(channel)
        await asyncio.sleep(0.5)
        received = 0
        for i in range(n):
            await pub_bus.publish(channel, Echo(data=str(i).encode()))
            outcome.issued += 1
            if i % 10 == 0:  # the consumer wakes up now and then and takes one message
                await asyncio.sleep(0.001)
                if not sub.queue.empty():
                    sub.queue.get_nowait()
                    received += 1
        await asyncio.sleep(1.0)
        received += sub.queue.qsize()
        outcome.replies = received
        outcome.errors["DROPPED_COUNTED"] = sub.dropped
        outcome.lost = n - received - sub.dropped
    return outcome


def run_suite(short: bool) -> list[dict[str, Any]]:
    load_s, rate = (3.0, 10.0) if short else (9.0, 20.0)
    scenarios = [("kill -9 and restart the service", kill_restart_service),
                 ("SIGSTOP / SIGCONT the service", pause_service),
                 ("kill -9 and restart the router", kill_restart_router),
                 ("malformed and oversize requests", bad_messages)]
    out = [asyncio.run(_with_stack(name, fault, load_s=load_s, rate_rps=rate)).report() for name, fault in scenarios]
    out.append(asyncio.run(slow_consumer(Outcome("slow consumer of a reliable stream"))).report())
    return out


def cmd_faults(args: argparse.Namespace) -> int:
    reports = run_suite(args.short)
    if args.json:
        print(json.dumps({"scenarios": reports}))
    else:
        for r in reports:
            print(f"{r['scenario']:<40} issued {r['issued']:>4}  replies {r['replies']:>4}  lost {r['lost']:>3}  "
                  f"coded errors {r['coded_errors'] or '-'}  {'; '.join(r['notes'])}")
    return 0 if all(r["lost"] == 0 for r in reports) else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="fault suite: every call ends in a reply or a coded error")
    p.add_argument("--short", action="store_true", help="the short CI setting")
    p.add_argument("--json", action="store_true", help="print the outcomes as JSON")
    p.set_defaults(func=cmd_faults)
