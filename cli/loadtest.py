"""``loadtest``: open-loop load on one service alone, with synthetic valid requests.

Arrivals are scheduled at a fixed rate whatever the service does (open loop); at most
``concurrency`` calls are in flight and an arrival that finds them all busy is counted as
``CLIENT_SATURATED``. Latency counts from the scheduled arrival, so queueing is not hidden.
Every loop is bounded in count and time. The queue depth is sampled from each replica's ``health``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import numpy as np

from shared.settings import free_port

#: service -> default method to load
DEFAULT_METHOD = {"perception": "segment", "llm-reasoner": "task", "transfer": "transfer",
                  "grasp-planner": "plan_grasp", "robot-bridge": "health"}


def synthetic_requests(service: str, method: str) -> Callable[[int], object]:
    """``i -> request``: valid requests for ``service/method`` built from bundled data."""
    from cli import synthetic

    factory = synthetic.FACTORIES.get((service, method))
    if factory is None:
        known = ", ".join(f"{s}/{m}" for s, m in synthetic.FACTORIES)
        raise SystemExit(f"no synthetic requests for {service}/{method} (known: {known})")
    return factory()


@dataclass
class LoadResult:
    service: str
    method: str
    replicas: int
    rate_rps: float
    duration_s: float
    concurrency: int
    sent: int
    completed: int
    wall_s: float
    latencies_s: list[float]
    errors: Counter[str]
    queue_depth: list[int]

    def report(self) -> dict:
        lat = np.asarray(self.latencies_s) * 1000 if self.latencies_s else np.zeros(1)
        return {
            "service": self.service, "method": self.method, "replicas": self.replicas,
            "rate_rps": self.rate_rps, "duration_s": self.duration_s, "concurrency": self.concurrency,
            "sent": self.sent, "completed": self.completed,
            "throughput_rps": round(self.completed / self.wall_s, 2) if self.wall_s else 0.0,
            "latency_ms": {q: round(float(np.percentile(lat, p)), 2)
                           for q, p in (("p50", 50), ("p90", 90), ("p99", 99), ("max", 100))},
            "errors": dict(self.errors),
            "queue_depth": {"max": max(self.queue_depth, default=0),
                            "mean": round(float(np.mean(self.queue_depth)), 2) if self.queue_depth else 0.0},
        }


async def run_load(bus, service: str, method: str, make: Callable[[int], object], *, rate_rps: float,
                   duration_s: float, concurrency: int, replicas: int, timeout_s: float | None = None) -> LoadResult:
    """Drive ``service/method`` open-loop for ``duration_s`` (bounded: at most rate*duration calls)."""
    from shared.bus import BusError
    from shared.channels import health, rpc

    channel = rpc(service, method)
    n_total = max(1, int(rate_rps * duration_s))
    requests = [make(i) for i in range(min(n_total, 16))]  # a few distinct ones, reused
    latencies: list[float] = []
    errors: Counter[str] = Counter()
    depth: list[int] = []
    inflight = 0
    done = asyncio.Event()
    t0 = time.monotonic()

    async def one(i: int, scheduled: float) -> None:
        nonlocal inflight
        try:
            await bus.call(channel, requests[i % len(requests)], timeout_s=timeout_s)
            latencies.append(time.monotonic() - scheduled)
        except BusError as exc:
            errors[str(exc.code)] += 1
        finally:
            inflight -= 1

    async def sample_depth() -> None:
        while not done.is_set():
            for _svc, instance in await bus.alive(service, timeout_s=0.5):
                with contextlib.suppress(BusError):
                    h = await bus.call(health(service), _health_request(),
                                       key=f"{health(service).key(bus.robot)}/{instance}", timeout_s=0.5)
                    depth.append(h.inflight + h.queued)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), 0.5)

    sampler = asyncio.create_task(sample_depth())
    tasks = []
    sent = 0
    for i in range(n_total):
        scheduled = t0 + i / rate_rps
        await asyncio.sleep(max(0.0, scheduled - time.monotonic()))
        if inflight >= concurrency:
            errors["CLIENT_SATURATED"] += 1
            continue
        inflight += 1
        sent += 1
        tasks.append(asyncio.create_task(one(i, scheduled)))
    if tasks:
        await asyncio.wait(tasks, timeout=(timeout_s or channel.timeout_s) + 5)
    wall = time.monotonic() - t0
    done.set()
    await sampler
    return LoadResult(service, method, replicas, rate_rps, duration_s, concurrency, sent, len(latencies),
                      wall, latencies, errors, depth)


def _health_request():
    from shared.wire.common import HealthRequest

    return HealthRequest()


@contextlib.asynccontextmanager
async def replicas_of(service: str, n: int, robot: str = "r1") -> AsyncIterator[object]:
    """A private router and ``n`` replicas of ``service`` on loopback; yields a client bus."""
    from cli.stack import LocalStack, open_client

    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}", robot=robot, services=(service,) * n)
    stack.start()
    try:
        await stack.wait_healthy()
        bus = await open_client(stack.endpoint, robot)
        try:
            for _ in range(200):  # wait until every replica's liveliness is seen (bounded)
                if len(await bus.alive(service, timeout_s=0.5)) >= n:
                    break
                await asyncio.sleep(0.1)
            yield bus
        finally:
            await bus.close()
    finally:
        stack.stop()


def cmd_loadtest(args: argparse.Namespace) -> int:
    method = args.method or DEFAULT_METHOD[args.service]
    make = synthetic_requests(args.service, method)

    async def one_setting(n: int) -> dict:
        if args.endpoint:
            from cli.stack import open_client

            async with await open_client(args.endpoint, args.robot) as bus:
                result = await run_load(bus, args.service, method, make, rate_rps=args.rate,
                                        duration_s=args.duration, concurrency=args.concurrency, replicas=n)
        else:
            async with replicas_of(args.service, n, args.robot) as bus:
                await run_load(bus, args.service, method, make, rate_rps=args.rate, duration_s=min(2.0, args.duration),
                               concurrency=args.concurrency, replicas=n)  # warm-up, not reported
                result = await run_load(bus, args.service, method, make, rate_rps=args.rate,
                                        duration_s=args.duration, concurrency=args.concurrency, replicas=n)
        return result.report()

    reports = [asyncio.run(one_setting(n)) for n in args.replicas]
    if args.json:
        print(json.dumps({"runs": reports}))
    else:
        print(f"{'replicas':>8} {'sent':>6} {'done':>6} {'thr/s':>7} {'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} "
              f"{'depth max':>9} errors")
        for r in reports:
            lat = r["latency_ms"]
            print(f"{r['replicas']:>8} {r['sent']:>6} {r['completed']:>6} {r['throughput_rps']:>7.2f} "
                  f"{lat['p50']:>8.1f} {lat['p90']:>8.1f} {lat['p99']:>8.1f} {r['queue_depth']['max']:>9} "
                  f"{r['errors'] or '-'}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("loadtest", help="open-loop load on one service alone (synthetic valid requests)")
    p.add_argument("service", choices=sorted(DEFAULT_METHOD))
    p.add_argument("--method", help="RPC method (default: the service's main one)")
    p.add_argument("--rate", type=float, required=True, help="arrivals per second")
    p.add_argument("--duration", type=float, required=True, help="seconds of load")
    p.add_argument("--concurrency", type=int, default=8, help="most calls in flight")
    p.add_argument("--replicas", type=int, nargs="+", default=[1],
                   help="replica counts to run one after the other (e.g. 1 2); ignored with --endpoint")
    p.add_argument("--endpoint", help="load a running deployment instead of starting private replicas")
    p.add_argument("--robot", default="r1", help="robot name in the bus keys (default r1)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_loadtest)
