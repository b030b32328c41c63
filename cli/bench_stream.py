"""``bench stream``: RGB-D frames on perception's ``frames`` stream against a bare zenoh put/subscribe.

One publisher (this process) and one sink process, peer to peer on loopback. The publisher sends a
640x480 RGB-D :class:`~shared.wire.common.Frame` at a fixed rate, alternating in chunks between our
stream (``Bus.publish`` on ``aft/<robot>/perception/stream/frames``: msgpack envelope, latest-only
DROP congestion control) and a bare zenoh publisher of the same bytes (an 8-byte timestamp, the RGB
and the depth) on another key. The sink takes our frames where perception takes them (``Bus.subscribe``
: decoded, through the event loop) and the bare ones in the zenoh callback (``to_bytes``). Latency is
the sink's wall clock minus the publisher's at the put (``ts_ns`` of the envelope / the 8-byte stamp;
one host, one clock). CPU is each process's user + system time over each path's chunks.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np

from shared.settings import BusSettings, free_port, load_settings

RAW_FRAMES_KEY = "aft/{robot}/bench/raw/frames"
PATHS = ("ours", "zenoh")


def _latency_stats(latencies_ms: list[float]) -> dict[str, float | None]:
    if not latencies_ms:
        return {"p50": None, "p99": None}
    a = np.asarray(latencies_ms)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


# ---- the sink (a separate process) -------------------------------------------------------------------


def cmd_stream_sink(args: argparse.Namespace) -> int:
    """Subscribe to both paths; on SIGTERM print ``{path: [[put ns, latency ms], ...], "replaced": [n]}``
    as one JSON line."""
    from shared.bus import Bus
    from shared.channels import stream

    settings = load_settings(BusSettings, mode="peer", connect=[args.connect], listen=[])
    received: dict[str, list[tuple[int, float]]] = {p: [] for p in PATHS}
    replaced: list[int] = []  # our frames a newer one replaced before perception took them (latest wins)

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        async with await Bus.open(settings, name="bench-sink") as bus:
            frames = bus.subscribe(stream("perception", "frames"))

            def raw(sample) -> None:  # bare zenoh: in zenoh's callback thread
                data = sample.payload.to_bytes()
                put_ns = struct.unpack_from("<q", data)[0]
                received["zenoh"].append((put_ns, (time.time_ns() - put_ns) / 1e6))

            subscriber = bus.session.declare_subscriber(RAW_FRAMES_KEY.format(robot=settings.robot), raw)

            async def follow() -> None:
                async for _frame, meta in frames:
                    received["ours"].append((meta.ts_ns, (time.time_ns() - meta.ts_ns) / 1e6))

            task = asyncio.create_task(follow())
            print("ready", flush=True)
            await stop.wait()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            subscriber.undeclare()
            replaced.append(frames.dropped)

    asyncio.run(run())
    print(json.dumps({**received, "replaced": replaced}), flush=True)
    return 0


# ---- the publisher -------------------------------------------------------------------------------------


def bench_frame(width: int = 640, height: int = 480, seed: int = 0):
    """A (height, width) RGB-D frame: random colours, depth 0.5-2 m (random, so nothing compresses)."""
    from shared.wire.common import Frame

    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0.0, width / 2], [0.0, 600.0, height / 2], [0.0, 0.0, 1.0]])
    return Frame(rgb=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
                 depth=rng.uniform(0.5, 2.0, (height, width)).astype(np.float32), K=K)


def _cpu_s(pid: int) -> float:
    import psutil

    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


async def _publish_chunk(bus, path: str, frame, rate_hz: float, duration_s: float, raw_pub) -> int:
    """Publish ``frame`` on ``path`` at ``rate_hz`` for ``duration_s`` on an absolute schedule; frames sent."""
    from shared.channels import stream

    channel = stream("perception", "frames")
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    sent = 0
    while sent < round(duration_s * rate_hz):
        delay = t0 + sent * period - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        if path == "ours":
            await bus.publish(channel, frame.model_copy(update={"stamp_ns": time.time_ns()}))
        else:
            raw_pub.put(struct.pack("<q", time.time_ns()) + frame.rgb.tobytes() + frame.depth.tobytes())
        sent += 1
    return sent


def bench_stream(rate_hz: float = 30.0, duration_s: float = 20.0, chunks: int = 4, width: int = 640,
                 height: int = 480) -> dict:
    """Both paths for ``duration_s`` each at ``rate_hz``, alternating in ``2 * chunks`` chunks; the report."""
    import zenoh

    from shared.bus import Bus

    listen = f"tcp/127.0.0.1:{free_port()}"
    settings = load_settings(BusSettings, mode="peer", listen=[listen], connect=[])
    frame = bench_frame(width, height)
    env = {**os.environ, "AFT_LOG_LEVEL": "WARNING", "AFT_ROBOT": settings.robot}
    load_before = os.getloadavg()

    async def run() -> dict:
        async with await Bus.open(settings, name="bench-stream") as bus:
            sink = subprocess.Popen([sys.executable, "-m", "cli.main", "bench", "stream-sink", "--connect", listen],
                                    stdout=subprocess.PIPE, env=env)
            try:
                line = await asyncio.to_thread(sink.stdout.readline) if sink.stdout else b""
                if line.decode().strip() != "ready":
                    raise RuntimeError(f"stream sink did not start ({line!r})")
                raw_pub = bus.session.declare_publisher(RAW_FRAMES_KEY.format(robot=settings.robot),
                                                        congestion_control=zenoh.CongestionControl.DROP)
                await asyncio.sleep(0.5)  # discovery
                for path in PATHS:  # warm-up, not counted
                    await _publish_chunk(bus, path, frame, rate_hz, 0.5, raw_pub)
                await asyncio.sleep(0.3)
                start_ns = time.time_ns()
                sent = dict.fromkeys(PATHS, 0)
                wall = dict.fromkeys(PATHS, 0.0)  # publishing and landing: CPU shares
                publishing = dict.fromkeys(PATHS, 0.0)  # publishing: frames per second
                cpu = {p: {"publisher_s": 0.0, "subscriber_s": 0.0} for p in PATHS}
                for k in range(2 * chunks):
                    path = PATHS[k % 2] if (k // 2) % 2 == 0 else PATHS[1 - k % 2]  # ABBA
                    c_pub, c_sub, t = _cpu_s(os.getpid()), _cpu_s(sink.pid), time.perf_counter()
                    sent[path] += await _publish_chunk(bus, path, frame, rate_hz, duration_s / chunks, raw_pub)
                    publishing[path] += time.perf_counter() - t
                    await asyncio.sleep(0.1)  # let the last frames land
                    wall[path] += time.perf_counter() - t
                    cpu[path]["publisher_s"] += _cpu_s(os.getpid()) - c_pub
                    cpu[path]["subscriber_s"] += _cpu_s(sink.pid) - c_sub
                raw_pub.undeclare()
            finally:
                sink.send_signal(signal.SIGTERM)
                out, _ = await asyncio.to_thread(sink.communicate, timeout=30)
            lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
            received = json.loads(lines[-1]) if lines else {p: [] for p in PATHS}
            rows = {}
            for path in PATHS:
                lat = [ms for put_ns, ms in received[path] if put_ns >= start_ns]
                rows[path] = {"sent": sent[path], "received": len(lat),
                              "frames_per_s": round(len(lat) / max(publishing[path], 1e-9), 2),
                              "latency_ms": _latency_stats(lat),
                              "cpu_percent": {k: round(100 * v / max(wall[path], 1e-9), 1)
                                              for k, v in cpu[path].items()}}
            # ours only: frames a newer one replaced in the latest-only queue before the consumer took
            # them (warm-up frames included)
            rows["ours"]["replaced_before_taken"] = (received.get("replaced") or [None])[0]
            return rows

    rows = asyncio.run(run())
    ours, bare = rows["ours"]["latency_ms"], rows["zenoh"]["latency_ms"]
    ratio = (round(ours["p50"] / bare["p50"], 3) if ours["p50"] is not None and bare["p50"] else None)
    return {"rate_hz": rate_hz, "duration_s_per_path": duration_s, "chunks_per_path": chunks,
            "frame": {"width": width, "height": height,
                      "bytes": int(frame.rgb.nbytes + frame.depth.nbytes)},
            "topology": "peer-to-peer, loopback, two processes", "paths": rows,
            "latency_ratio_p50": ratio,
            "meets_target": bool(rows["ours"]["frames_per_s"] >= 0.97 * rate_hz and ratio is not None
                                 and ratio <= 1.5),
            "load_average": {"before": [round(x, 2) for x in load_before],
                             "after": [round(x, 2) for x in os.getloadavg()]}}
