"""Test helpers: unique loopback ports, an in-process router, services in-process or as processes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import psutil

from shared.bus import Bus, BusError
from shared.channels import health, rpc
from shared.pipeline import Pipeline
from shared.service import Service
from shared.settings import BusSettings, EnvSettings, free_port
from shared.wire.common import HealthRequest

REPO = Path(__file__).resolve().parents[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def peer_settings(router: str, **kw: object) -> BusSettings:
    """A peer on loopback that dials ``router``; multicast off."""
    return BusSettings(mode="peer", connect=[router], listen=["tcp/127.0.0.1:0"], **kw)  # type: ignore[arg-type]


def client_settings(router: str, **kw: object) -> BusSettings:
    return BusSettings(mode="client", connect=[router], **kw)  # type: ignore[arg-type]


@contextlib.asynccontextmanager
async def router(port: int | None = None) -> AsyncIterator[str]:
    """A zenoh-python session in router mode on a unique loopback port; yields its endpoint."""
    ep = endpoint(port or free_port())
    bus = await Bus.open(BusSettings(mode="router", listen=[ep]), "router")
    try:
        yield ep
    finally:
        await bus.close()


@contextlib.asynccontextmanager
async def replaying_planner(router_endpoint: str, method: str,
                            first_answer: Callable[[Any, Any], Awaitable[Any]]) -> AsyncIterator[Pipeline]:
    """A process on the grasp planner's key that serves ``method`` by recording the reply
    ``first_answer(request, ctx)`` gives the first request and replaying it to every later one (anyone
    may answer on the planner's key); yields the :class:`Pipeline` of a client on ``router_endpoint``."""
    answered: list[Any] = []

    async def replay(request: Any, ctx: Any) -> Any:
        if not answered:
            answered.append(await first_answer(request, ctx))
        return answered[0]

    async with await Bus.open(peer_settings(router_endpoint), "grasp-planner") as planner, \
            await Bus.open(client_settings(router_endpoint), "cli") as bus:
        planner.serve(rpc("grasp-planner", method), replay)
        await asyncio.sleep(0.3)
        yield Pipeline(bus)


async def wait_healthy(bus: Bus, service: str, timeout_s: float = 20.0) -> None:
    """Poll ``health`` until the service answers ``ok``; raises ``TimeoutError``."""
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            reply = await bus.call(health(service), HealthRequest(), timeout_s=1.0)
            if reply.status == "ok":
                return
        except BusError as exc:
            last = exc
        await asyncio.sleep(0.1)
    raise TimeoutError(f"{service} not healthy after {timeout_s} s (last: {last})")


@contextlib.asynccontextmanager
async def running(service_cls: type[Service], bus_settings: BusSettings,
                  settings: EnvSettings | None = None) -> AsyncIterator[Service]:
    """Run a service in this event loop until the block exits."""
    svc = service_cls(bus_settings, settings)
    stop = asyncio.Event()
    task = asyncio.create_task(svc.run(stop))
    try:
        for _ in range(1200):  # 60 s: setup warms the first request's code paths up (slow on a loaded machine)
            if svc.status == "ok" or task.done():
                break
            await asyncio.sleep(0.05)
        if task.done():
            task.result()
        yield svc
    finally:
        stop.set()
        await asyncio.wait_for(task, 20)


def spawn(module: str, bus: BusSettings, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """Start ``python -m <module>`` as its own process on the given bus settings."""
    cmd = [sys.executable, "-m", module, "--mode", bus.effective_mode(), "--robot", bus.robot,
           "--instance", bus.instance]
    for ep in bus.connect or []:
        cmd += ["--connect", ep]
    for ep in bus.listen or []:
        cmd += ["--listen", ep]
    full_env = {**os.environ, "PYTHONPATH": str(REPO), "AFT_LOG_LEVEL": "WARNING", **(env or {})}
    return subprocess.Popen([*cmd, *args], cwd=REPO, env=full_env)


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 15.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(timeout_s)


async def wait_alive(bus: Bus, ok, service: str = "*", timeout_s: float = 10.0) -> bool:
    """Ask liveliness until ``ok(alive)`` holds: a token declared just now may reach the router
    after the service's queryables do, later still on a loaded machine."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ok(await bus.alive(service, timeout_s=2.0)):
            return True
        await asyncio.sleep(0.1)
    return False


@contextlib.contextmanager
def local_stack(services: tuple[str, ...] | None = None, healthy_within_s: float | None = 240.0,
                env: dict[str, str] | None = None):
    """A local stack (``aft-handover up``'s, or ``services``) on a free port, its processes with
    ``env`` added, stopped afterwards; waited healthy for ``healthy_within_s`` unless ``None``."""
    from cli.stack import LocalStack

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    s = LocalStack(endpoint=endpoint, env=env, **({} if services is None else {"services": services}))
    s.start()
    try:
        if healthy_within_s is not None:
            asyncio.run(s.wait_healthy(healthy_within_s))
        yield s
    finally:
        s.stop()


CLI = [sys.executable, "-m", "cli.main"]
#: For a stack whose test is not about the exemplar library: the transfer loads the hammer's exemplar
#: alone (the network, its warm-up and each request's work unchanged). Its start then takes seconds
#: instead of the half minute (on a quiet 2-core machine) that the descriptors and shape signatures
#: of the whole library take.
HAMMER_ONLY_TRANSFER = {"AFT_TRANSFER_EXEMPLARS": "hammer-hammer"}


class DetachedStack:
    """What ``up --detach`` left running: its endpoint and its processes (from its state file)."""

    def __init__(self, endpoint: str, state: dict) -> None:
        self.endpoint = endpoint
        self.pids: dict[str, int] = {name: proc["pid"] for name, proc in state["processes"].items()}

    async def wait_healthy(self, timeout_s: float) -> None:
        """Until every service of the stack answers ``health`` with ``ok``; raises ``TimeoutError``."""
        from cli.stack import open_client

        async with await open_client(self.endpoint, wait_s=min(60.0, timeout_s)) as bus:
            deadline = time.monotonic() + timeout_s
            for service in self.pids:
                if service != "router":
                    await wait_healthy(bus, service, max(1.0, deadline - time.monotonic()))


@contextlib.contextmanager
def detached_stack(timeout_s: float = 240.0) -> Iterator[DetachedStack]:
    """A stack started with ``up --detach`` on a free port (its state, keys and logs in this
    process's ``AFT_STATE_DIR``, where ``handover`` looks for the bridge's key), stopped with ``down``
    afterwards. Checks what ``up`` prints, that ``down`` of another endpoint leaves it alone, that
    ``down`` stops every process of it and removes the keys ``up`` made."""
    from cli.stack import stack_keys_dir, state_file

    ep = endpoint(free_port())
    up = subprocess.run([*CLI, "up", "--detach", "--endpoint", ep, "--timeout", str(timeout_s)], cwd=REPO,
                        capture_output=True, text=True, timeout=timeout_s + 60)
    assert up.returncode == 0, up.stderr
    assert len(up.stdout.strip().splitlines()) == 2, up.stdout  # "up on ..." and "detached ...": no service output
    keys_dir = stack_keys_dir(ep)
    assert sorted(keys_dir.glob("*-ed25519.key")), f"up made no signing keys in {keys_dir}"
    detached = DetachedStack(ep, json.loads(state_file(ep).read_text()))
    try:
        other = subprocess.run([*CLI, "down", "--endpoint", endpoint(free_port())], cwd=REPO,
                               capture_output=True, text=True, timeout=60)
        assert other.returncode == 1 and all(psutil.pid_exists(p) for p in detached.pids.values())
        yield detached
    finally:
        down = subprocess.run([*CLI, "down", "--endpoint", ep], cwd=REPO, capture_output=True, text=True,
                              timeout=60)
        assert down.returncode == 0, down.stdout + down.stderr
        gone = psutil.wait_procs([psutil.Process(p) for p in detached.pids.values() if psutil.pid_exists(p)],
                                 timeout=30)[1]
        assert not gone, f"still running after down: {gone}"
        assert not keys_dir.exists(), f"down left the stack's keys behind: {list(keys_dir.iterdir())}"
