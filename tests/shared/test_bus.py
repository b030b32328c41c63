"""Real zenoh: two processes, peer-to-peer and through a router, loopback only, multicast off."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator

import msgpack
import numpy as np
import pytest
import zenoh

from shared.bus import (
    BadReply,
    Bus,
    BusError,
    NoResponder,
    RemoteError,
    RpcTimeout,
    _keep_thread_state,
    is_loopback,
)
from shared.channels import BENCH_ECHO, CHANNELS, RpcChannel, max_message_bytes, shm_warm_key
from shared.errors import ErrorCode
from shared.messages import array_to_wire, encode
from shared.settings import BusSettings, OnboardBusSettings, free_port
from shared.wire.common import Echo
from tests.helpers import REPO, endpoint, router, wait_alive
from tests.procs.echo_server import FAIL, SLOW, SMALL, Sleep

TOPOLOGIES = ["peer-to-peer", "router"]


def spawn_echo(connect: list[str], listen: list[str]) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "tests.procs.echo_server", "--mode", "peer", "--instance", "echo1"]
    cmd += [a for ep in connect for a in ("--connect", ep)] + [a for ep in listen for a in ("--listen", ep)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
    return proc


@contextlib.asynccontextmanager
async def topology(kind: str) -> AsyncIterator[tuple[Bus, subprocess.Popen[bytes]]]:
    """A client bus here and the echo server in another process, wired as ``kind``."""
    async with contextlib.AsyncExitStack() as stack:
        if kind == "router":
            ep = await stack.enter_async_context(router())
            server = spawn_echo([ep], ["tcp/127.0.0.1:0"])
            client = BusSettings(mode="client", connect=[ep])
        else:
            ep = endpoint(free_port())
            server = spawn_echo([], [ep])
            client = BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"])
        try:
            bus = await Bus.open(client, name="test")
            stack.push_async_callback(bus.close)
            await wait_for_key(bus)
            yield bus, server
        finally:
            if server.poll() is None:
                server.terminate()
            server.wait(10)


async def wait_for_key(bus: Bus, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            await bus.call(BENCH_ECHO, Echo(data=b"ping"), timeout_s=1.0)
            return
        except NoResponder:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)


@pytest.mark.parametrize("kind", TOPOLOGIES)
async def test_rpc_happy_path_across_processes(kind):
    async with topology(kind) as (bus, _):
        values = np.random.default_rng(0).normal(size=(1000, 3)).astype(np.float32)
        reply = await bus.call(BENCH_ECHO, Echo(data=b"x" * 240_000, values=values))
        assert reply.data == b"x" * 240_000
        np.testing.assert_array_equal(reply.values, values)
        replies = await asyncio.gather(*(bus.call(BENCH_ECHO, Echo(data=str(i).encode())) for i in range(50)))
        assert [r.data for r in replies] == [str(i).encode() for i in range(50)]


@pytest.mark.parametrize("kind", TOPOLOGIES)
async def test_deadline_expiry_is_a_timeout(kind):
    async with topology(kind) as (bus, _):
        t0 = time.monotonic()
        with pytest.raises(RpcTimeout) as err:
            await bus.call(SLOW, Sleep(seconds=3.0), timeout_s=0.3)
        assert err.value.code == ErrorCode.DEADLINE_EXCEEDED and err.value.retryable
        assert time.monotonic() - t0 < 1.5
        # the server enforced the same deadline and still serves
        assert (await bus.call(SLOW, Sleep(seconds=0.0), timeout_s=2.0)).data == b"slept"


@pytest.mark.parametrize("kind", TOPOLOGIES)
async def test_no_responder_and_remote_error(kind):
    async with topology(kind) as (bus, _):
        with pytest.raises(NoResponder) as err:
            await bus.call(BENCH_ECHO, Echo(), key="aft/r1/nobody/rpc/here", timeout_s=2.0)
        assert err.value.code == ErrorCode.UNAVAILABLE
        with pytest.raises(RemoteError) as err:
            await bus.call(FAIL, Echo(data=b"what"))
        assert err.value.code == "NOT_FOUND" and err.value.details == {"asked": "what"}
        assert not err.value.retryable


def _envelope(schema: str, v: int, body: object) -> bytes:
    return msgpack.packb({"schema": schema, "v": v, "id": "t", "body": body}, use_bin_type=True)


@pytest.mark.parametrize("kind", TOPOLOGIES)
async def test_bad_requests_get_coded_errors_and_the_service_keeps_serving(kind):
    nan = np.zeros((4, 3), np.float32)
    nan[1, 1] = np.nan
    cases = [
        (b"\x93\xc1", ErrorCode.BAD_MESSAGE),
        (b"not msgpack at all \xff\xfe", ErrorCode.BAD_MESSAGE),
        (_envelope("aft.common.Echo", 9, {}), ErrorCode.UNSUPPORTED_VERSION),
        (_envelope("aft.common.Other", 1, {}), ErrorCode.SCHEMA_MISMATCH),
        (_envelope("aft.common.Echo", 1, {"values": array_to_wire(nan)}), ErrorCode.INVALID_ARGUMENT),
    ]
    async with topology(kind) as (bus, _):
        key = BENCH_ECHO.key("r1")
        for payload, code in cases:
            with pytest.raises(RemoteError) as err:
                await bus.request_raw(key, payload, 2.0)
            assert err.value.code == code, payload
        with pytest.raises(RemoteError) as err:
            await bus.call(SMALL, Echo(data=b"x" * 100_000))
        assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE
        assert (await bus.call(BENCH_ECHO, Echo(data=b"still here"))).data == b"still here"


async def test_bad_reply_is_told_apart():
    async with router() as ep:
        server = await Bus.open(BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"]), "s")
        client = await Bus.open(BusSettings(mode="client", connect=[ep]), "c")
        try:
            key = "aft/r1/bench/rpc/garbage"
            server.session.declare_queryable(key, lambda q: (q.reply(key, b"\xff\xfe garbage"), q.drop()))
            await asyncio.sleep(0.3)
            with pytest.raises(BadReply):
                await client.call(BENCH_ECHO, Echo(), key=key, timeout_s=2.0)
            other = "aft/r1/bench/rpc/other"  # a well-formed reply, but to some other request
            server.session.declare_queryable(other, lambda q: (q.reply(other, encode(Echo(), id="f" * 32)), q.drop()))
            await asyncio.sleep(0.3)
            with pytest.raises(BadReply, match="answers request 'ffff"):
                await client.call(BENCH_ECHO, Echo(), key=other, timeout_s=2.0)
        finally:
            await client.close()
            await server.close()


@pytest.mark.parametrize("kind", TOPOLOGIES)
async def test_liveliness_appears_and_disappears_on_sigkill(kind):
    async with topology(kind) as (bus, server):
        events: list[tuple[bool, str, str]] = []
        bus.watch_alive(lambda alive, s, i: events.append((alive, s, i)), service="bench")
        for _ in range(100):
            if (True, "bench", "echo1") in events:
                break
            await asyncio.sleep(0.05)
        assert (True, "bench", "echo1") in events
        assert await wait_alive(bus, lambda alive: ("bench", "echo1") in alive, "bench")
        server.send_signal(signal.SIGKILL)
        server.wait(5)
        for _ in range(200):
            if (False, "bench", "echo1") in events:
                break
            await asyncio.sleep(0.05)
        assert (False, "bench", "echo1") in events
        assert await wait_alive(bus, lambda alive: alive == [], "bench")




async def test_server_process_stops_cleanly_on_sigterm():
    ep = endpoint(free_port())
    server = spawn_echo([], [ep])
    server.terminate()
    assert server.wait(10) == 0


async def test_calls_spread_over_replicas_and_survive_one_dying():
    async with router() as ep:
        replicas = [subprocess.Popen([sys.executable, "-m", "tests.procs.echo_server", "--connect", ep, "--listen",
                                      "tcp/127.0.0.1:0", "--instance", f"e{i}"], cwd=REPO, stdout=subprocess.PIPE)
                    for i in range(2)]
        try:
            for proc in replicas:
                assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
            async with await Bus.open(BusSettings(mode="client", connect=[ep]), "t") as bus:
                await wait_for_key(bus)
                assert await wait_alive(bus, lambda alive: len(alive) == 2, "bench")
                answered_by: list[str] = []
                original = bus.request_raw

                async def recording(key: str, payload: bytes, timeout_s: float, **kw) -> bytes:
                    answered_by.append(key.rsplit("/", 1)[-1])
                    return await original(key, payload, timeout_s, **kw)

                bus.request_raw = recording  # type: ignore[method-assign]
                for _ in range(3):  # the first calls may precede the liveliness history
                    await bus.call(BENCH_ECHO, Echo(data=b"warm"))
                answered_by.clear()
                await asyncio.gather(*(bus.call(BENCH_ECHO, Echo(data=b"x")) for _ in range(60)))
                assert 15 <= answered_by.count("e0") <= 45 and answered_by.count("e0") + answered_by.count("e1") == 60
                replicas[0].send_signal(signal.SIGKILL)
                replicas[0].wait(5)
                replies = await asyncio.gather(*(bus.call(BENCH_ECHO, Echo(data=b"y")) for _ in range(20)))
                assert all(r.data == b"y" for r in replies)
        finally:
            for proc in replicas:
                if proc.poll() is None:
                    proc.terminate()
                proc.wait(10)


async def test_zenoh_threads_keep_their_python_thread_state():
    """A ``threading.local`` set in one zenoh callback is seen by the next one on the same thread:
    the thread state is no longer rebuilt for every callback."""
    async with router() as ep:
        bus = await Bus.open(BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"]), "t")
        publisher = zenoh.open(BusSettings(mode="client", connect=[ep]).to_zenoh())
        try:
            marks = threading.local()
            seen: list[tuple[int, bool]] = []

            def on_sample(sample: zenoh.Sample) -> None:
                seen.append((threading.get_native_id(), getattr(marks, "here", False)))
                marks.here = True
                _keep_thread_state()

            key = "aft/r1/test/thread-state"
            sub = bus.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
            await asyncio.sleep(0.3)
            for i in range(30):
                publisher.put(key, str(i))
                await asyncio.sleep(0.005)
            for _ in range(100):
                if len(seen) == 30:
                    break
                await asyncio.sleep(0.02)
            assert len(seen) == 30
            threads = {tid for tid, _ in seen}
            assert sum(not kept for _, kept in seen) == len(threads)  # only each thread's first callback
            sub.undeclare()
        finally:
            publisher.close()
            await bus.close()


_CHURN = """
import resource, sys
from shared.bus import set_payload_buffers
if sys.argv[1] == "recycled":
    set_payload_buffers("recycle")
def churn():  # three 1 MiB payload copies made and freed, as a message round trip does
    for _ in range(20):
        a, b, c = bytes(1 << 20), bytes(1 << 20), bytes(1 << 20)
        del a, b, c
churn()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
churn()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the allocator settings are glibc's")
def test_payload_buffers_are_recycled_instead_of_faulted_in_again():
    faults = {mode: int(subprocess.run([sys.executable, "-c", _CHURN, mode], cwd=REPO, capture_output=True,
                                       text=True, check=True).stdout)
              for mode in ("default", "recycled")}
    assert faults["default"] > 200, f"glibc did not trim here, nothing to compare: {faults}"
    assert faults["recycled"] < 20, faults


_WORKER_ARENA = """
import ctypes, re, sys, threading
from shared.bus import set_payload_buffers
set_payload_buffers(sys.argv[1])
def anon_mb():
    return int(re.search(r"RssAnon:\\s+(\\d+)", open("/proc/self/status").read()).group(1)) / 1024
def worker():  # payloads copied out and decoded in a worker thread, as the bus does with large ones
    for n in (16 << 20, 8 << 20, 4 << 20):
        data = b"\\x80" * n
        del data
before = anon_mb()
thread = threading.Thread(target=worker)
thread.start()
thread.join()
ctypes.CDLL(None).malloc_trim(0)
print(anon_mb() - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the allocator settings are glibc's")
def test_payload_buffers_leave_no_memory_in_a_worker_threads_arena():
    """``recycle`` keeps every thread in the one arena ``malloc_trim`` empties (unless glibc's own
    ``MALLOC_ARENA_MAX`` says otherwise); ``release`` unmaps."""
    runs = {"recycle, MALLOC_ARENA_MAX=8": ("recycle", {"MALLOC_ARENA_MAX": "8"}), "recycle": ("recycle", {}),
            "release": ("release", {})}
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"}
    kept = {name: float(subprocess.run([sys.executable, "-c", _WORKER_ARENA, mode], cwd=REPO, capture_output=True,
                                       text=True, check=True, env={**env, **extra}).stdout)
            for name, (mode, extra) in runs.items()}
    print(f"MB kept after 28 MB of payloads freed in a worker thread and malloc_trim: {kept}")
    assert kept["recycle, MALLOC_ARENA_MAX=8"] > 8, f"the worker's arena kept nothing here, nothing to compare: {kept}"
    assert kept["recycle"] < 4 and kept["release"] < 4, kept


def test_every_process_drops_messages_longer_than_any_channel_allows_and_the_bridge_maps_no_shared_memory():
    conf = BusSettings().to_zenoh()
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == max_message_bytes()
    assert max_message_bytes() == max(ch.max_reply_bytes for ch in CHANNELS if isinstance(ch, RpcChannel)) + (64 << 10)
    onboard = OnboardBusSettings().to_zenoh()
    assert json.loads(onboard.get_json("transport/shared_memory/enabled")) is False
    assert OnboardBusSettings().payload_buffers == "release" and BusSettings().payload_buffers == "recycle"


@pytest.mark.parametrize(("endpoint_text", "loopback"), [
    ("tcp/127.0.0.1:7447", True), ("tls/localhost:7447#iface=lo", True), ("tcp/[::1]:7447", True),
    ("tcp/127.1.2.3:1", True), ("tcp/10.0.0.2:7447", False), ("tls/gpu-server:7447", False),
    ("udp/[fe80::1]:7447", False), ("tcp/0.0.0.0:7447", False)])
def test_only_a_loopback_endpoint_is_a_peer_that_shares_this_hosts_memory(endpoint_text, loopback):
    assert is_loopback(endpoint_text) is loopback


async def test_shared_memory_is_warmed_through_the_local_router_and_only_there():
    """After the warm-up (its own messages counted only when they arrive in shared memory), this
    process's next large message reaches another client of the router in shared memory
    (``ZBytes.as_shm``); a bus with shared memory off, or with no loopback endpoint to dial, does nothing."""
    async with router() as ep:
        async with await Bus.open(BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"]), "svc") as bus:
            key = shm_warm_key(bus.robot, bus.settings.instance)
            warm_s = await bus.warm_shared_memory(timeout_s=5.0)
            assert warm_s is not None and 0 < warm_s < 5.0
            seen: list[bool] = []
            watcher = zenoh.open(BusSettings(mode="client", connect=[ep]).to_zenoh())
            try:
                watcher.declare_subscriber(key, lambda sample: seen.append(sample.payload.as_shm() is not None))
                for _ in range(100):  # until the subscription has travelled here: at most 2 s
                    bus.session.put(key, bytes(1 << 20))
                    await asyncio.sleep(0.02)
                    if seen:
                        break
            finally:
                watcher.close()
            assert seen and seen[0], seen
        off = BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"], shared_memory=False)
        async with await Bus.open(off, "svc") as bus:
            assert await bus.warm_shared_memory() is None
    async with await Bus.open(BusSettings(mode="peer", connect=[], listen=[endpoint(free_port())]), "svc") as bus:
        assert await bus.warm_shared_memory() is None


async def test_a_message_over_the_transport_limit_is_dropped_and_the_link_survives(monkeypatch):
    """zenoh drops a message longer than ``max_message_size`` before assembling it (here 1 MiB instead of
    the table's 64 MiB, to keep the test light); the caller of our bus is refused at once instead of
    timing out, and the same link carries the next message."""
    monkeypatch.setattr("shared.channels.max_message_bytes", lambda: 1 << 20)
    monkeypatch.setattr("shared.bus._MAX_MESSAGE_BYTES", 1 << 20)
    async with router() as ep:
        server = await Bus.open(BusSettings(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"]), "s")
        client = await Bus.open(BusSettings(mode="client", connect=[ep]), "c")
        try:
            async def echo(request: Echo, ctx) -> Echo:
                return request

            served = server.serve(BENCH_ECHO, echo)
            await asyncio.sleep(0.3)
            key = BENCH_ECHO.key("r1")
            replies = await asyncio.to_thread(lambda: list(client.session.get(key, payload=b"\x80" * (2 << 20),
                                                                              timeout=1.5)))
            assert all(r.ok is None for r in replies) and served.served == served.errors == 0  # nothing arrived
            with pytest.raises(BusError) as refused:
                await client.request_raw(key, b"\x80" * (2 << 20), 5.0)
            assert refused.value.code == ErrorCode.PAYLOAD_TOO_LARGE
            assert (await client.call(BENCH_ECHO, Echo(data=b"x" * 500_000))).data == b"x" * 500_000
        finally:
            await client.close()
            await server.close()
