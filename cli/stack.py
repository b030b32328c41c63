"""``up``, ``down``, ``status``, ``router``, ``channels``: the local stack and the bus."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import psutil

from shared.channels import SERVICES
from shared.settings import BusSettings, load_settings

log = logging.getLogger(__name__)

#: Where the local stack's router listens unless told otherwise.
LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"


class StackError(RuntimeError):
    """The local stack did not come up (or is not there); the message says what happened."""


def service_module(service: str) -> str:
    return f"services.{service.replace('-', '_')}"


def state_dir() -> Path:
    return Path(os.environ.get("AFT_STATE_DIR", Path.home() / ".cache" / "aft-handover"))


def state_file(endpoint: str) -> Path:
    """Where ``up --detach`` records the stack it left on ``endpoint`` (one file per endpoint)."""
    return state_dir() / f"stack-{re.sub(r'[^A-Za-z0-9]+', '_', endpoint).strip('_')}.json"


def _started_at(pid: int) -> float | None:
    """The process's start time (to tell it from a later process with a reused pid), ``None`` if gone."""
    try:
        return psutil.Process(pid).create_time()
    except psutil.Error:
        return None


def stack_keys_dir(endpoint: str) -> Path:
    """Where the local stack at ``endpoint`` keeps its signing keys (under ``AFT_STATE_DIR``)."""
    return state_dir() / "keys" / re.sub(r"[^A-Za-z0-9]+", "_", endpoint).strip("_")


def remove_stack_keys(endpoint: str) -> None:
    """Delete the key pairs a start made for the stack at ``endpoint`` (the files
    :func:`cli.certs.make_signing_keys` writes), and their folder once nothing else is in it; keys a
    user put anywhere else, or beside them, are left alone."""
    from cli.certs import SIGNING_KEYS

    keys = stack_keys_dir(endpoint)
    for stem in SIGNING_KEYS:
        for suffix in (".key", ".pub"):
            (keys / f"{stem}{suffix}").unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # not there, or holds something else
        keys.rmdir()


@dataclass
class LocalStack:
    """The router and the five services as child processes on loopback (peers, multicast off).

    Each start makes the stack's own signing keys (:func:`stack_keys_dir`, private keys 0600) and
    hands them to the planner and the bridge, so that on the local default too only the planner can
    move the arm; keys already given in the environment (a deployment's) are kept."""

    endpoint: str = LOCAL_ENDPOINT
    robot: str = "r1"
    services: tuple[str, ...] = SERVICES
    env: dict[str, str] | None = None
    #: Detached: each process's stdout and stderr go to ``<log_dir>/<name>.log``, stdin is closed.
    log_dir: Path | None = None

    def __post_init__(self) -> None:
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self.commands: dict[str, list[str]] = {}
        self.keys_dir = stack_keys_dir(self.endpoint)
        self.key_env: dict[str, str] = {}

    def _spawn(self, name: str, cmd: list[str]) -> None:
        env = {**self.key_env, **os.environ, "AFT_ROBOT": self.robot, **(self.env or {})}
        env.setdefault("AFT_LOG_LEVEL", "WARNING")
        env.setdefault("AFT_REPLICAS", str(max(1, self.services.count(name.split("#")[0]))))  # thread budget
        self.commands[name] = cmd
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            with open(self.log_dir / f"{name}.log", "ab") as log_file:
                self.processes[name] = subprocess.Popen(cmd, env=env, start_new_session=True, stdin=subprocess.DEVNULL,
                                                        stdout=log_file, stderr=subprocess.STDOUT)
            return
        quiet = subprocess.DEVNULL if name == "router" else None  # keep our stdout for reports
        self.processes[name] = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=quiet)

    def start(self) -> None:
        from cli.certs import make_signing_keys, signing_env

        make_signing_keys(self.keys_dir)
        self.key_env = signing_env(self.keys_dir)
        py = sys.executable
        self._spawn("router", [py, "-m", "cli.main", "router", "--listen", self.endpoint])
        time.sleep(0.3)
        for k, service in enumerate(self.services):
            name = service if self.services.count(service) == 1 else f"{service}#{k}"
            self._spawn(name, [py, "-m", service_module(service), "--mode", "peer",
                               "--connect", self.endpoint, "--listen", "tcp/127.0.0.1:0"])

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to one process of the stack (``router`` or a service); SIGKILL waits for it."""
        self.processes[name].send_signal(sig)
        if sig == signal.SIGKILL:
            self.processes[name].wait(10)

    def restart(self, name: str) -> None:
        """Start one process again with the command it had (after a kill)."""
        self._spawn(name, self.commands[name])

    async def wait_healthy(self, timeout_s: float = 120.0) -> dict[str, str]:
        """Poll every service's health until all answer ``ok``; returns ``{service: status}``."""
        deadline = time.monotonic() + timeout_s
        status: dict[str, str] = {}
        try:
            bus = await open_client(self.endpoint, self.robot, wait_s=min(60.0, timeout_s))
        except Exception as exc:
            raise StackError(f"the stack's router at {self.endpoint} did not come up: {exc}") from None
        async with bus:
            while time.monotonic() < deadline:
                status = await health_of(bus, tuple(dict.fromkeys(self.services)))
                if all(s == "ok" for s in status.values()):
                    return status
                dead = [n for n, p in self.processes.items() if p.poll() is not None]
                if dead:
                    raise StackError(f"stack process(es) exited during start: {', '.join(dead)}")
                await asyncio.sleep(0.5)
        raise StackError(f"services of the stack not healthy after {timeout_s:g} s: {status}")

    def stop(self, timeout_s: float = 15.0) -> None:
        """SIGTERM the services, then the router; SIGKILL what does not stop in time."""
        order = [n for n in self.processes if n != "router"] + ["router"]
        for name in order:
            proc = self.processes.get(name)
            if proc and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)  # a paused process could not act on SIGTERM
                proc.terminate()
        for name in order:
            proc = self.processes.get(name)
            if proc is None:
                continue
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %g s, killing it", name, timeout_s)
                proc.kill()
                proc.wait(5)
        remove_stack_keys(self.endpoint)


async def open_client(endpoint: str | None, robot: str = "r1", *, wait_s: float = 0.0, config: str | None = None):
    """A client session on the router at ``endpoint`` (or the one ``config`` names: TLS sites),
    retrying for ``wait_s`` (a router process that was just started may not listen yet)."""
    from shared.bus import Bus

    settings = load_settings(BusSettings, mode="client", connect=[endpoint] if endpoint else None, robot=robot,
                             zenoh_config=config, connect_timeout_s=3.0)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return await Bus.open(settings, name="cli")
        except Exception:
            if time.monotonic() >= deadline:
                raise
            await asyncio.sleep(0.2)


async def health_of(bus, services: tuple[str, ...]) -> dict[str, str]:
    """``{service: status}``; ``missing`` where nobody answers ``health``."""
    from shared.bus import BusError
    from shared.channels import health
    from shared.wire.common import HealthRequest

    async def one(service: str) -> str:
        try:
            return (await bus.call(health(service), HealthRequest(), timeout_s=2.0)).status
        except BusError:
            return "missing"

    results = await asyncio.gather(*(one(s) for s in services))
    return dict(zip(services, results, strict=True))


# ---- commands ---------------------------------------------------------------------------------------


def stack_services(ros2: bool = False) -> tuple[str, ...]:
    """The five services, and the ROS 2 role when asked or ``AFT_ROS2_ENABLED`` is set."""
    if not ros2:
        from services.ros2_bridge.service import Ros2Settings

        ros2 = load_settings(Ros2Settings).enabled
    return (*SERVICES, "ros2-bridge") if ros2 else SERVICES


def _recorded(endpoint: str) -> dict | None:
    """The state ``up --detach`` left for ``endpoint`` if any of its processes still runs, else ``None``."""
    path = state_file(endpoint)
    if not path.exists():
        return None
    state = json.loads(path.read_text())
    if any(_started_at(p["pid"]) == p["started_at"] for p in state["processes"].values()):
        return state
    path.unlink()  # every process of it is gone: a stale record
    return None


def cmd_up(args: argparse.Namespace) -> int:
    if args.detach and _recorded(args.endpoint):
        print(f"error: a detached stack already runs on {args.endpoint}; stop it with "
              f"`aft-handover down --endpoint {args.endpoint}`", file=sys.stderr)
        return 1
    path = state_file(args.endpoint)
    stack = LocalStack(endpoint=args.endpoint, robot=args.robot, services=stack_services(args.ros2),
                       log_dir=path.with_suffix("") if args.detach else None)
    stop = {"now": False}

    def on_signal(signum: int, frame: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    stack.start()
    detached = False
    try:
        status = asyncio.run(stack.wait_healthy(args.timeout))
        print(f"local stack up on {args.endpoint}: " + ", ".join(f"{k} {v}" for k, v in status.items()))
        if args.detach:
            processes = {n: {"pid": p.pid, "started_at": _started_at(p.pid)} for n, p in stack.processes.items()}
            path.write_text(json.dumps({"endpoint": args.endpoint, "robot": args.robot, "processes": processes}))
            print(f"detached (logs in {stack.log_dir}); stop with `aft-handover down --endpoint {args.endpoint}`")
            detached = True
            return 0
        print("Ctrl-C stops it")
        while not stop["now"]:
            dead = [n for n, p in stack.processes.items() if p.poll() is not None]
            if dead:
                print(f"stack process(es) exited: {', '.join(dead)}", file=sys.stderr)
                return 1
            time.sleep(0.2)
        return 0
    except (TimeoutError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        if not detached:  # also when start failed in --detach mode: leave nothing behind
            stack.stop()


def cmd_down(args: argparse.Namespace) -> int:
    state = _recorded(args.endpoint)
    if state is None:
        print(f"no detached stack recorded on {args.endpoint}")
        return 1
    order = sorted(state["processes"].items(), key=lambda kv: kv[0] == "router")  # the router last
    for name, proc in order:
        if _started_at(proc["pid"]) != proc["started_at"]:
            continue  # gone, or its pid now belongs to another process: not ours to signal
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc["pid"], signal.SIGTERM)
            print(f"stopped {name} (pid {proc['pid']})")
    state_file(args.endpoint).unlink()
    remove_stack_keys(args.endpoint)  # what `up` made for this stack; the services read them at start
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    endpoint = args.endpoint or (None if args.config else LOCAL_ENDPOINT)
    where = endpoint or args.config

    async def run() -> tuple[list[tuple[str, str]], dict[str, str]] | str:
        try:
            bus = await open_client(endpoint, args.robot, config=args.config)
        except Exception as exc:  # zenoh's own error types: nobody listens there
            return " ".join(str(exc).split()) or type(exc).__name__
        async with bus:
            alive = await bus.alive(timeout_s=args.timeout)
            status = await health_of(bus, SERVICES)
        return alive, status

    outcome = asyncio.run(run())
    if isinstance(outcome, str):
        if args.json:
            print(json.dumps({s: {"alive": False, "instances": [], "health": "unreachable"} for s in SERVICES}))
        else:
            print(f"nothing running: cannot reach the bus at {where} ({outcome})")
        return 3
    alive, status = outcome
    instances = {s: [i for (svc, i) in alive if svc == s] for s in SERVICES}
    if args.json:
        print(json.dumps({s: {"alive": bool(instances[s]), "instances": instances[s], "health": status[s]}
                          for s in SERVICES}))
    elif not any(instances.values()) and all(h == "missing" for h in status.values()):
        print(f"nothing running: the bus at {where} answers, but no service is alive on robot {args.robot}")
    else:
        print(f"{'service':<15} {'alive':<6} {'health':<9} instances")
        for s in SERVICES:
            print(f"{s:<15} {'yes' if instances[s] else 'no':<6} {status[s]:<9} {', '.join(instances[s]) or '-'}")
    return 0 if all(instances.values()) else 3


def cmd_router(args: argparse.Namespace) -> int:
    from shared.bus import Bus

    default_listen = None if args.config else [LOCAL_ENDPOINT]  # a config file names its own endpoints
    settings = load_settings(BusSettings, mode="router", listen=args.listen or default_listen,
                             connect=args.connect, zenoh_config=args.config)

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        async with await Bus.open(settings, name="router"):
            log.info("zenoh router listening on %s", settings.listen)
            listen = settings.listen or json.loads(settings.to_zenoh().get_json("listen/endpoints") or "[]")
            print(f"router listening on {', '.join(map(str, listen))}", flush=True)
            await stop.wait()

    asyncio.run(run())
    return 0


def cmd_channels(args: argparse.Namespace) -> int:
    from shared.channels import describe

    print(describe(args.robot))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    def bus_flags(p: argparse.ArgumentParser) -> None:
        p.add_argument("--endpoint", default=os.environ.get("AFT_ENDPOINT", LOCAL_ENDPOINT),
                       help=f"router endpoint of the stack (AFT_ENDPOINT, default {LOCAL_ENDPOINT})")
        p.add_argument("--robot", default=os.environ.get("AFT_ROBOT", "r1"),
                       help="robot name in the bus keys (AFT_ROBOT, default r1)")

    p = sub.add_parser("up", help="start the router and the five services on loopback, wait until healthy")
    bus_flags(p)
    p.add_argument("--timeout", type=float, default=180.0, help="seconds to wait for health")
    p.add_argument("--detach", action="store_true", help="leave the stack running in the background")
    p.add_argument("--ros2", action="store_true",
                   help="also start the ROS 2 role over rmw_zenoh (AFT_ROS2_ENABLED=1; needs the ros2 extra)")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("down", help="stop the stack `up --detach` started on an endpoint (only that one)")
    p.add_argument("--endpoint", default=os.environ.get("AFT_ENDPOINT", LOCAL_ENDPOINT),
                   help=f"the endpoint it was started on (AFT_ENDPOINT, default {LOCAL_ENDPOINT})")
    p.set_defaults(func=cmd_down)

    p = sub.add_parser("status", help="which services are alive (liveliness) and healthy")
    p.add_argument("--endpoint", default=os.environ.get("AFT_ENDPOINT"),
                   help=f"router endpoint (AFT_ENDPOINT; default {LOCAL_ENDPOINT}, or the --config file's)")
    p.add_argument("--config", "-c", default=os.environ.get("AFT_ZENOH_CONFIG"),
                   help="zenoh JSON5 client config, e.g. deploy/onboard-tls.json5 (AFT_ZENOH_CONFIG)")
    p.add_argument("--robot", default=os.environ.get("AFT_ROBOT", "r1"),
                   help="robot name in the bus keys (AFT_ROBOT, default r1)")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to collect liveliness tokens (default 1)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("router", help="a zenoh router from zenoh-python (for sites without zenohd)")
    p.add_argument("--listen", "-l", action="append", help=f"endpoint to listen on (default {LOCAL_ENDPOINT})")
    p.add_argument("--connect", "-e", action="append", help="other routers to dial")
    p.add_argument("--config", "-c", help="zenoh JSON5 config (TLS, access control ...)")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("channels", help="print the channel registry as a Markdown table")
    p.add_argument("--robot", default="<robot>", help="robot name to print in the keys (default <robot>)")
    p.set_defaults(func=cmd_channels)
