"""``bench``: benchmarks that print figures side by side, measured in one run.

``bench bus``: our RPC (codec + envelope + asyncio bridge) against a bare zenoh get/reply, same
processes, same topology, same payloads.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from shared.settings import BusSettings, free_port, load_settings

log = logging.getLogger(__name__)

RAW_ECHO_KEY = "aft/{robot}/bench/raw/echo"


def percentiles_ms(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1000
    return {"p50": round(float(np.percentile(a, 50)), 4), "p90": round(float(np.percentile(a, 90)), 4),
            "p99": round(float(np.percentile(a, 99)), 4)}


# ---- the echo server (a separate process) ---------------------------------------------------------


def cmd_echo_server(args: argparse.Namespace) -> int:
    """Serve ``bench/echo`` through our Bus and a bare zenoh queryable on ``bench/raw/echo``."""
    import zenoh

    from shared.bus import Bus
    from shared.channels import BENCH_ECHO

    settings = load_settings(BusSettings, mode="peer", listen=[args.listen], connect=[])

    async def echo(request, ctx):
        return request

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        async with await Bus.open(settings, name="bench") as bus:
            bus.serve(BENCH_ECHO, echo)
            raw_key = RAW_ECHO_KEY.format(robot=settings.robot)

            def raw(query: zenoh.Query) -> None:  # bare zenoh: reply from zenoh's callback thread
                query.reply(raw_key, query.payload.to_bytes() if query.payload else b"")
                query.drop()

            queryable = bus.session.declare_queryable(raw_key, raw, complete=True)
            print("ready", flush=True)
            await stop.wait()
            queryable.undeclare()

    asyncio.run(run())
    return 0


# ---- bench bus --------------------------------------------------------------------------------------


async def _bench_rpc(bus, payload: bytes, n: int) -> list[float]:
    from shared.channels import BENCH_ECHO
    from shared.wire.common import Echo

    request = Echo(data=payload)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        reply = await bus.call(BENCH_ECHO, request, timeout_s=5.0)
        times.append(time.perf_counter() - t0)
        if len(reply.data) != len(payload):
            raise RuntimeError("echo returned a different payload")
    return times


def _bench_raw(session, key: str, payload: bytes, n: int) -> list[float]:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        replies = [r.ok.payload.to_bytes() for r in session.get(key, payload=payload, timeout=5.0)
                   if r.ok is not None]
        times.append(time.perf_counter() - t0)
        if not replies or len(replies[0]) != len(payload):
            raise RuntimeError("bare echo failed")
    return times


def bench_bus(sizes: list[int], n: int, warmup: int = 50) -> dict:
    """Spawn the echo server, measure both paths interleaved per size, return the report."""
    from shared.bus import Bus

    listen = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "AFT_LOG_LEVEL": "WARNING"}
    server = subprocess.Popen([sys.executable, "-m", "cli.main", "bench", "echo-server", "--listen", listen],
                              stdout=subprocess.PIPE, env=env)
    try:
        line = server.stdout.readline().decode().strip() if server.stdout else ""
        if line != "ready":
            raise RuntimeError(f"echo server did not start ({line!r})")
        settings = load_settings(BusSettings, mode="peer", connect=[listen], listen=["tcp/127.0.0.1:0"])

        async def run() -> dict:
            rows = []
            async with await Bus.open(settings, name="bench-client") as bus:
                raw_key = RAW_ECHO_KEY.format(robot=settings.robot)
                await asyncio.sleep(0.3)
                for size in sizes:
                    payload = os.urandom(size)
                    await _bench_rpc(bus, payload, warmup)
                    _bench_raw(bus.session, raw_key, payload, warmup)
                    rpc, raw = [], []
                    for _ in range(4):  # interleave so drift hits both alike
                        rpc += await _bench_rpc(bus, payload, n // 4)
                        raw += _bench_raw(bus.session, raw_key, payload, n // 4)
                    r, z = percentiles_ms(rpc), percentiles_ms(raw)
                    rows.append({"bytes": size, "n": len(rpc), "rpc_ms": r, "zenoh_ms": z,
                                 "ratio_p50": round(r["p50"] / z["p50"], 3)})
            return {"payloads": rows, "topology": "peer-to-peer, loopback, two processes"}

        return asyncio.run(run())
    finally:
        server.terminate()
        server.wait(10)


def cmd_bench_bus(args: argparse.Namespace) -> int:
    report = bench_bus(args.sizes, args.n)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{'bytes':>8} {'rpc p50':>9} {'rpc p99':>9} {'zenoh p50':>10} {'zenoh p99':>10} {'ratio p50':>9}")
        for row in report["payloads"]:
            r, z = row["rpc_ms"], row["zenoh_ms"]
            print(f"{row['bytes']:>8} {r['p50']:>8.3f}ms {r['p99']:>8.3f}ms {z['p50']:>9.3f}ms "
                  f"{z['p99']:>9.3f}ms {row['ratio_p50']:>9.2f}")
    return 0


# ---- bench (all): stages, pipeline over the bus vs in-process, memory -----------------------------


class InProcessBus:
    """The pipeline's view of a bus, answered by service objects in this process: the handlers are
    called directly, with no serialisation and no transport (the services still own a private,
    unconnected zenoh session for what their ``setup`` declares)."""

    def __init__(self, services: dict[str, object], robot: str = "r1") -> None:
        self.services = services
        self.robot = robot

    async def call_with_meta(self, channel, request, *, timeout_s=None, robot=None, key=None):
        """The handler's reply; its ``ServiceError`` or crash comes back as the real bus sends them,
        a :class:`RemoteError` with the service's code or ``INTERNAL``."""
        from shared.bus import RemoteError, RequestContext, ServiceError
        from shared.messages import ErrorCode, Meta

        service = self.services[channel.service]
        meta = Meta(schema=request.SCHEMA, version=request.VERSION,
                    deadline_ns=time.time_ns() + int((timeout_s or channel.timeout_s) * 1e9), src="bench/inproc")
        try:
            handler = service.handlers()[channel.method]
            reply = await handler(request, RequestContext(meta=meta, key=channel.key(self.robot)))
        except ServiceError as exc:
            raise RemoteError(exc.message, code=exc.code, retryable=exc.retryable, details=exc.details) from None
        except Exception as exc:
            log.exception("%s/%s failed", channel.service, channel.method)
            raise RemoteError(f"{type(exc).__name__}: {exc}", code=ErrorCode.INTERNAL) from exc
        return reply, Meta(schema=reply.SCHEMA, version=reply.VERSION, src=f"{service.name}/inproc")

    async def call(self, channel, request, **kw):
        return (await self.call_with_meta(channel, request, **kw))[0]


PIPELINE_SERVICES = ("perception", "llm-reasoner", "transfer", "grasp-planner")


def _stats(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples)
    return {"p50": round(float(np.median(a)), 1), "p90": round(float(np.percentile(a, 90)), 1)}


def _per_stage(runs: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    return {stage: _stats([r[stage] for r in runs if stage in r]) for stage in runs[0]}


async def _plan_runs(pipeline, frame, object_name: str, task: str, repeats: int) -> list[dict[str, float]]:
    await pipeline.plan(frame, object_name, task)  # warm-up
    runs = []
    for _ in range(repeats):
        runs.append(dict((await pipeline.plan(frame, object_name, task)).timings_ms))
    return runs


async def bench_pipeline(scene: Path, object_name: str, task: str, repeats: int) -> dict:
    """The pipeline on a warm local stack over the bus, then in-process, same scene, same run."""
    import importlib

    from cli.plan import frame_of
    from cli.stack import LocalStack, open_client
    from shared.bus import Bus
    from shared.pipeline import Pipeline
    from shared.settings import BusSettings

    frame = frame_of(scene)
    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}")
    stack.start()
    try:
        await stack.wait_healthy()
        async with await open_client(stack.endpoint) as bus:
            over_bus = await _plan_runs(Pipeline(bus), frame, object_name, task, repeats)
            memory = {}
            from shared.channels import health
            from shared.wire.common import HealthRequest

            for service in stack.services:
                memory[service] = round((await bus.call(health(service), HealthRequest())).rss_mb, 1)
    finally:
        stack.stop()
    services = {}
    private = await Bus.open(BusSettings(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"]), "bench-inproc")
    try:
        for name in PIPELINE_SERVICES:
            module = importlib.import_module(f"services.{name.replace('-', '_')}.service")
            cls = next(v for v in vars(module).values()
                       if isinstance(v, type) and getattr(v, "name", None) == name and v.__module__ == module.__name__)
            svc = cls(BusSettings(mode="peer", connect=[], listen=[]))
            svc.bus = private
            await svc.setup()
            services[name] = svc
        in_process = await _plan_runs(Pipeline(InProcessBus(services)), frame, object_name, task, repeats)
    finally:
        for svc in services.values():
            await svc.teardown()
        await private.close()
    bus_stats, local_stats = _per_stage(over_bus), _per_stage(in_process)
    return {"scene": scene.name, "object": object_name, "task": task, "repeats": repeats,
            "over_bus_ms": bus_stats, "in_process_ms": local_stats,
            "bus_overhead_ratio_p50": round(bus_stats["total"]["p50"] / local_stats["total"]["p50"], 3),
            "service_rss_mb": memory}


def bench_stages(repeats: int) -> dict:
    """Each heavy stage alone, in this process, on its standard input size."""
    from services.grasp_planner.bench import bench_plan_grasp
    from services.perception.bench import bench_segment
    from services.transfer.bench import bench_transfer

    return {"perception_640x480": bench_segment(repeats=repeats),
            "transfer_3000_points": bench_transfer(n_points=3000, repeats=repeats),
            "grasp_planner_3000_points": bench_plan_grasp(n_points=3000, repeats=repeats)}


def cmd_bench_all(args: argparse.Namespace) -> int:
    from database.scenes import bundled_scene

    scene, object_name, task = bundled_scene(args.scene)
    report = {"stages": bench_stages(args.repeats),
              "pipeline": asyncio.run(bench_pipeline(scene, object_name, args.task or task, args.repeats)),
              "bus": bench_bus([1024, 240 * 1024], 200)}
    if args.json:
        print(json.dumps(report))
        return 0
    p = report["pipeline"]
    print(f"pipeline on {p['scene']} ({p['object']} / {p['task']}), {p['repeats']} warm runs, median / p90 ms:")
    print(f"{'stage':<20} {'over the bus':>16} {'in-process':>16}")
    for stage, b in p["over_bus_ms"].items():
        local = p["in_process_ms"].get(stage, {"p50": float("nan"), "p90": float("nan")})
        print(f"{stage:<20} {b['p50']:>8.1f} / {b['p90']:<6.1f} {local['p50']:>8.1f} / {local['p90']:<6.1f}")
    print(f"bus overhead (end to end, p50): x{p['bus_overhead_ratio_p50']:.3f}")
    print("service memory (RSS MB): " + ", ".join(f"{k} {v}" for k, v in p["service_rss_mb"].items()))
    for name, figures in report["stages"].items():
        print(f"stage {name}: " + ", ".join(f"{k} {v}" for k, v in figures.items()))
    for row in report["bus"]["payloads"]:
        print(f"bus {row['bytes']} B: rpc p50 {row['rpc_ms']['p50']} ms vs zenoh {row['zenoh_ms']['p50']} ms "
              f"(x{row['ratio_p50']})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="benchmarks (figures side by side, one run); no WHAT = everything")
    bench.add_argument("--json", action="store_true")
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--scene", default=None, help="bundled scene name (default: the first)")
    bench.add_argument("--task", default=None)
    bench.set_defaults(func=cmd_bench_all)
    bsub = bench.add_subparsers(dest="bench_command", required=False, metavar="WHAT")

    p = bsub.add_parser("bus", help="our RPC vs a bare zenoh get/reply, 1 KB and 240 KB")
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 240 * 1024])
    p.add_argument("-n", type=int, default=400, help="round trips per size and path")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_bus)

    p = bsub.add_parser("echo-server")  # internal: no help, so --help does not list it
    p.add_argument("--listen", required=True)
    p.set_defaults(func=cmd_echo_server)
