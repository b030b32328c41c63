"""Real zenoh: two processes, peer-to-peer and through a router, loopback only, multicast off."""

from __future__ import annotations

import asyncio
import contextlib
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

from shared.bus import BadReply, Bus, NoResponder, RemoteError, RpcTimeout, _keep_thread_state
from shared.channels import BENCH_ECHO
from shared.errors import ErrorCode
from shared.messages import array_to_wire
from shared.settings import BusSettings, free_port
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
from shared.bus import _recycle_payload_buffers
if sys.argv[1] == "recycled":
    _recycle_payload_buffers()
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
