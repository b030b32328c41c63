"""``bench``: benchmarks that print figures side by side, measured in one run.

``bench bus``: our RPC (codec + envelope + asyncio bridge) against a bare zenoh get/reply, same
processes, same topology, same payloads.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from shared.settings import BusSettings, free_port, load_settings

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


def register(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="benchmarks (figures side by side, one run)")
    bsub = bench.add_subparsers(dest="bench_command", required=True, metavar="WHAT")

    p = bsub.add_parser("bus", help="our RPC vs a bare zenoh get/reply, 1 KB and 240 KB")
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 240 * 1024])
    p.add_argument("-n", type=int, default=400, help="round trips per size and path")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_bus)

    p = bsub.add_parser("echo-server", help=argparse.SUPPRESS)
    p.add_argument("--listen", required=True)
    p.set_defaults(func=cmd_echo_server)
