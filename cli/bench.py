"""``bench``: benchmarks that print figures side by side, measured in one run.

``bench bus``: our RPC (codec + envelope + asyncio bridge) against a bare zenoh get/reply, same
processes, same topology, same payloads.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from cli.bench_stream import bench_stream, cmd_stream_sink
from shared.settings import BusSettings, free_port, load_settings
from shared.testing import InProcessBus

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


PIPELINE_SERVICES = ("perception", "llm-reasoner", "transfer", "grasp-planner")


def median_interval(samples: list[float], confidence: float = 0.95) -> tuple[float, float] | None:
    """A distribution-free ``confidence`` interval of the median of ``samples``: the order statistics
    ``(x_(k), x_(n+1-k))`` (1-based) for the smallest k with ``P(B <= k) >= alpha / 2``, B ~
    Binomial(n, 1/2), so that each tail ``P(B <= k - 1)`` is under ``alpha / 2``; ``None`` when there
    are too few samples (under 6 at 95 %)."""
    from scipy.stats import binom

    n = len(samples)
    k = int(binom.ppf((1 - confidence) / 2, n, 0.5))
    if k < 1:
        return None
    x = sorted(samples)
    return x[k - 1], x[n - k]


def _stats(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples)
    return {"p50": round(float(np.median(a)), 1), "p90": round(float(np.percentile(a, 90)), 1),
            "min": round(float(a.min()), 1), "max": round(float(a.max()), 1)}


def _per_stage(runs: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    return {stage: _stats([r[stage] for r in runs if stage in r]) for stage in runs[0]}


async def _plan(pipeline, frame, object_name: str, task: str) -> dict[str, dict[str, float]]:
    """One plan: the pipeline's stage timings and the transfer service's own parts (ms)."""
    result = await pipeline.plan(frame, object_name, task)
    return {"stages": dict(result.timings_ms), "transfer_parts": dict(result.transfer.timings_ms)}


async def _in_process_services(private) -> dict[str, object]:
    """The pipeline's services as objects of this process, set up and warmed up as their processes
    set them up."""
    import importlib

    from shared.settings import BusSettings

    services = {}
    for name in PIPELINE_SERVICES:
        module = importlib.import_module(f"services.{name.replace('-', '_')}.service")
        cls = next(v for v in vars(module).values()
                   if isinstance(v, type) and getattr(v, "name", None) == name and v.__module__ == module.__name__)
        svc = cls(BusSettings(mode="peer", connect=[], listen=[]))
        svc.bus = private
        services[name] = svc
        await svc.setup()
        await svc.warm_up()
    return services


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _cpu_jiffies() -> list[int] | None:
    """This host's CPU time by state since boot (``/proc/stat``: user, nice, system, idle, iowait, irq,
    softirq, steal, ...), or ``None`` off Linux."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def steal_percent(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of CPU time the hypervisor gave other guests between two :func:`_cpu_jiffies`
    readings (a virtual machine's neighbours: time our processes were ready but not run)."""
    if before is None or after is None or len(before) < 8 or len(after) < 8:
        return None
    total = sum(after) - sum(before)
    return round(100.0 * (after[7] - before[7]) / total, 2) if total > 0 else None


@contextlib.asynccontextmanager
async def _stack_just_up() -> AsyncIterator[tuple[Any, Any, float, float | None]]:
    """A local stack right after ``up`` and a client on it that has warmed its shared memory, as a
    long-lived caller (the ROS 2 bridge, a task loop) has before its first plan: ``(stack, client bus,
    seconds up took, seconds the client's warm-up took or None)``; ``down`` on exit."""
    from cli.stack import LocalStack, open_client

    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}")
    t_up = time.perf_counter()
    stack.start()
    try:
        await stack.wait_healthy()
        up_s = time.perf_counter() - t_up
        async with await open_client(stack.endpoint) as bus:
            yield stack, bus, up_s, await bus.warm_shared_memory()
    finally:
        stack.stop()


async def bench_pipeline(scene: Path, object_name: str, task: str, repeats: int, first_plans: int = 1) -> dict:
    """The pipeline on a local stack right after ``up`` (the first plan), then warm plans over the bus
    and in-process alternating plan by plan (ABBA order), same scene, same run; the ratio per pair.
    ``first_plans`` > 1 starts the stack that many times in all for the first plan (one sample
    against a median of ``repeats`` moved x0.94-1.53 between runs of the same code); its median counts."""
    from cli.plan import frame_of
    from shared.bus import Bus
    from shared.channels import health
    from shared.pipeline import Pipeline
    from shared.settings import BusSettings
    from shared.threads import thread_budget, usable_cores
    from shared.wire.common import HealthRequest

    frame = frame_of(scene)
    load_start, cpu_start = _load(), _cpu_jiffies()
    services: dict[str, object] = {}
    private = await Bus.open(BusSettings(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"]), "bench-inproc")
    try:
        async with _stack_just_up() as (stack, bus, up_s, client_warm_s):
            over_bus = Pipeline(bus)
            first_bus = await _plan(over_bus, frame, object_name, task)
            services = await _in_process_services(private)
            in_process = Pipeline(InProcessBus(services, wire=False))  # the handlers alone, no codec
            first_local = await _plan(in_process, frame, object_name, task)
            runs: dict[str, list[dict]] = {"bus": [], "in_process": []}
            for i in range(repeats):
                order = ("bus", "in_process") if i % 2 == 0 else ("in_process", "bus")
                for path in order:
                    runs[path].append(await _plan(over_bus if path == "bus" else in_process, frame, object_name,
                                                  task))
            memory = {s: round((await bus.call(health(s), HealthRequest())).rss_mb, 1) for s in stack.services}
    finally:
        for svc in services.values():
            await svc.teardown()
        await private.close()
    first_plans_ms = [first_bus["stages"]["total"]]
    for _ in range(first_plans - 1):
        async with _stack_just_up() as (_, bus, _, _):
            first_plans_ms.append((await _plan(Pipeline(bus), frame, object_name, task))["stages"]["total"])
    first_ms = float(np.median(first_plans_ms))
    ratios = [b["stages"]["total"] / p["stages"]["total"] for b, p in zip(runs["bus"], runs["in_process"], strict=True)]
    ci = median_interval(ratios)
    bus_stats = _per_stage([r["stages"] for r in runs["bus"]])
    local_stats = _per_stage([r["stages"] for r in runs["in_process"]])
    warm = bus_stats["total"]["p50"]
    return {"scene": scene.name, "object": object_name, "task": task, "repeats": repeats,
            "up_s": round(up_s, 2),
            "client_shared_memory_warm_ms": None if client_warm_s is None else round(client_warm_s * 1000, 1),
            "first_plan_ms": {"bus": round(first_ms, 1), "in_process": round(first_local["stages"]["total"], 1)},
            "first_plans_bus_ms": [round(t, 1) for t in first_plans_ms],
            "first_over_warm": round(first_ms / warm, 3),
            "first_plan_stages_ms": {k: round(v, 1) for k, v in first_bus["stages"].items()},
            "first_plan_transfer_parts_ms": {k: round(v, 1) for k, v in first_bus["transfer_parts"].items()},
            "over_bus_ms": bus_stats, "in_process_ms": local_stats,
            "transfer_parts_ms": {"bus": _per_stage([r["transfer_parts"] for r in runs["bus"]]),
                                  "in_process": _per_stage([r["transfer_parts"] for r in runs["in_process"]])},
            "bus_over_in_process": {"per_pair": [round(r, 3) for r in ratios],
                                    "p50": round(float(np.median(ratios)), 3),
                                    "p50_ci95": None if ci is None else [round(c, 3) for c in ci],
                                    "min": round(min(ratios), 3), "max": round(max(ratios), 3)},
            "service_rss_mb": memory,
            "threads": {"usable_cores": usable_cores(), "per_service": thread_budget()},
            "load_average": {"start": load_start, "end": _load()},
            "cpu_steal_percent": steal_percent(cpu_start, _cpu_jiffies())}


def bench_stages(repeats: int) -> dict:
    """Each heavy stage alone, in this process, on its standard input size."""
    from services.grasp_planner.bench import bench_plan_grasp
    from services.perception.bench import bench_segment
    from services.transfer.bench import bench_transfer

    return {"perception_640x480": bench_segment(repeats=repeats),
            "transfer_3000_points": bench_transfer(n_points=3000, repeats=repeats),
            "grasp_planner_3000_points": bench_plan_grasp(n_points=3000, repeats=repeats)}


def summary(pipeline: dict) -> dict:
    """The figures issue 19's targets name, from :func:`bench_pipeline`'s report."""
    parts = pipeline["transfer_parts_ms"]["bus"]
    return {"warm_ms_p50": pipeline["over_bus_ms"]["total"]["p50"],
            "first_over_warm": pipeline["first_over_warm"],
            "bus_over_in_process_p50": pipeline["bus_over_in_process"]["p50"],
            "bus_over_in_process_p50_ci95": pipeline["bus_over_in_process"]["p50_ci95"],
            "transfer_stage_ms_p50": pipeline["over_bus_ms"]["transfer"]["p50"],
            "transfer_parts_ms_p50": {k: v["p50"] for k, v in parts.items()},
            "load_average": pipeline["load_average"], "cpu_steal_percent": pipeline["cpu_steal_percent"]}


def cmd_bench_all(args: argparse.Namespace) -> int:
    from database.scenes import bundled_scene
    from shared.threads import limit_threads

    limit_threads()  # the in-process services get the thread pools the service processes get (before torch)

    scene, object_name, task = bundled_scene(args.scene)
    pipeline = asyncio.run(bench_pipeline(scene, object_name, args.task or task, args.repeats, args.first_plans))
    report = {"summary": summary(pipeline), "pipeline": pipeline, "stages": bench_stages(args.repeats),
              "bus": bench_bus([1024, 240 * 1024], 200), "load_average_end": _load()}
    if args.json:
        print(json.dumps(report))
        return 0
    p = report["pipeline"]
    print(f"pipeline on {p['scene']} ({p['object']} / {p['task']}), {p['repeats']} warm runs each path, "
          f"alternating; load average {p['load_average']['start']} -> {p['load_average']['end']}, "
          f"CPU steal {p['cpu_steal_percent']} %")
    ups = len(p["first_plans_bus_ms"])
    print(f"first plan after up: {p['first_plan_ms']['bus']:.1f} ms over the bus ("
          f"{f'median of {ups} ups' if ups > 1 else 'one up'}: {p['first_plans_bus_ms']}; "
          f"x{p['first_over_warm']:.2f} the warm median), "
          f"{p['first_plan_ms']['in_process']:.1f} ms in-process; up took {p['up_s']} s")
    print(f"{'stage':<20} {'over the bus p50 [min-max]':>28} {'in-process p50 [min-max]':>28}")
    for stage, b in p["over_bus_ms"].items():
        local = p["in_process_ms"].get(stage)
        right = f"{local['p50']:>8.1f} [{local['min']:.0f}-{local['max']:.0f}]" if local else ""
        print(f"{stage:<20} {b['p50']:>16.1f} [{b['min']:.0f}-{b['max']:.0f}] {right:>27}")
    print("transfer service parts (over the bus), p50 ms: "
          + ", ".join(f"{k} {v['p50']}" for k, v in p["transfer_parts_ms"]["bus"].items()))
    r = p["bus_over_in_process"]
    ci = "" if r["p50_ci95"] is None else f", 95 % interval of the p50 x{r['p50_ci95'][0]:.3f}-x{r['p50_ci95'][1]:.3f}"
    print(f"bus over in-process, per pair: p50 x{r['p50']:.3f}{ci} [x{r['min']:.3f}-x{r['max']:.3f}]")
    print("service memory (RSS MB): " + ", ".join(f"{k} {v}" for k, v in p["service_rss_mb"].items()))
    print(f"threads: {p['threads']['per_service']} per service on {p['threads']['usable_cores']} usable cores")
    for name, figures in report["stages"].items():
        print(f"stage {name}: " + ", ".join(f"{k} {v}" for k, v in figures.items()))
    for row in report["bus"]["payloads"]:
        print(f"bus {row['bytes']} B: rpc p50 {row['rpc_ms']['p50']} ms vs zenoh {row['zenoh_ms']['p50']} ms "
              f"(x{row['ratio_p50']})")
    print(f"load average at the end: {report['load_average_end']}")
    return 0


def cmd_bench_stream(args: argparse.Namespace) -> int:
    report = bench_stream(rate_hz=args.rate, duration_s=args.duration, chunks=args.chunks)
    if args.json:
        print(json.dumps(report))
        return 0
    f = report["frame"]
    print(f"{f['width']}x{f['height']} RGB-D ({f['bytes'] / 2**20:.2f} MiB) at {report['rate_hz']:g} Hz, "
          f"{report['duration_s_per_path']:g} s per path in {report['chunks_per_path']} chunks each, alternating; "
          f"load average {report['load_average']['before']} -> {report['load_average']['after']}")
    print(f"{'path':<8} {'sent':>5} {'recv':>5} {'frames/s':>9} {'p50 ms':>8} {'p99 ms':>8} {'pub CPU %':>10} "
          f"{'sub CPU %':>10}")
    for path, row in report["paths"].items():
        lat = row["latency_ms"]
        print(f"{path:<8} {row['sent']:>5} {row['received']:>5} {row['frames_per_s']:>9.2f} {lat['p50'] or 0:>8.2f} "
              f"{lat['p99'] or 0:>8.2f} {row['cpu_percent']['publisher_s']:>10.1f} "
              f"{row['cpu_percent']['subscriber_s']:>10.1f}")
    print(f"latency ours / bare zenoh (p50): x{report['latency_ratio_p50']}; target met: {report['meets_target']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="benchmarks (figures side by side, one run); no WHAT = everything")
    bench.add_argument("--json", action="store_true")
    bench.add_argument("--repeats", type=int, default=20,
                       help="warm plans per path, alternated (default 20: the p50 of 10 pair ratios moved +-0.04)")
    bench.add_argument("--first-plans", type=int, default=3,
                       help="start the stack this many times for the first plan after up; its median counts")
    bench.add_argument("--scene", default=None, help="bundled scene name (default: the first)")
    bench.add_argument("--task", default=None)
    bench.set_defaults(func=cmd_bench_all)
    bsub = bench.add_subparsers(dest="bench_command", required=False, metavar="WHAT")

    p = bsub.add_parser("bus", help="our RPC vs a bare zenoh get/reply, 1 KB and 240 KB")
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 240 * 1024])
    p.add_argument("-n", type=int, default=400, help="round trips per size and path")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_bus)

    p = bsub.add_parser("stream", help="640x480 RGB-D frames on perception's frames stream vs bare zenoh")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per path (default 20)")
    p.add_argument("--chunks", type=int, default=4, help="chunks per path, alternated (default 4)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_stream)

    p = bsub.add_parser("echo-server")  # internal: no help, so --help does not list it
    p.add_argument("--listen", required=True)
    p.set_defaults(func=cmd_echo_server)

    p = bsub.add_parser("stream-sink")  # internal, like echo-server
    p.add_argument("--connect", required=True)
    p.set_defaults(func=cmd_stream_sink)
