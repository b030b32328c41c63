"""The ``Service`` base: lifespan, declared handlers, health, graceful shutdown on SIGTERM/SIGINT.

A service is a class with a wire ``name`` and async methods marked ``@handles("<method>")``; each
method answers the channel ``shared.channels.rpc(name, method)``. ``run_service(MyService)`` is
the whole ``__main__`` of a service package.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from typing import Any, ClassVar, TypeVar

import psutil

from shared.bus import Bus, RequestContext
from shared.channels import health, rpc
from shared.settings import BusSettings, EnvSettings, load_settings
from shared.wire.common import HealthReply, HealthRequest

log = logging.getLogger(__name__)
F = TypeVar("F", bound=Callable[..., Any])


def handles(method: str) -> Callable[[F], F]:
    """Mark an async method ``(self, request, ctx) -> reply`` as the handler of ``method``."""

    def mark(fn: F) -> F:
        fn.__aft_method__ = method  # type: ignore[attr-defined]
        return fn

    return mark


def package_version() -> str:
    try:
        return version("aft-handover")
    except PackageNotFoundError:
        return "0+unknown"


class Service:
    """Base of the five services. Subclasses set ``name`` (and ``settings_model``), override
    :meth:`setup` / :meth:`teardown` and declare handlers with :func:`handles`."""

    name: ClassVar[str] = ""
    settings_model: ClassVar[type[EnvSettings] | None] = None
    #: How the process joins the bus (:class:`OnboardBusSettings` for the robot's computer).
    bus_settings_model: ClassVar[type[BusSettings]] = BusSettings

    def __init__(self, bus_settings: BusSettings | None = None, settings: EnvSettings | None = None) -> None:
        self.bus_settings = bus_settings or load_settings(self.bus_settings_model)
        if settings is None and self.settings_model is not None:
            settings = load_settings(self.settings_model)
        self.settings = settings
        self.bus: Bus | None = None
        self.status = "starting"
        self.started_at = time.monotonic()
        self.loop_lag_ms = 0.0
        self.stop_event: asyncio.Event | None = None

    # ---- to override --------------------------------------------------------------------------------

    async def setup(self) -> None:
        """Load models and caches before the handlers are declared."""

    async def warm_up(self) -> None:
        """Run one synthetic request through what :meth:`setup` built, after the bus has warmed its
        shared memory and before the handlers are declared. Later than setup because of memory: every
        thread allocates from one malloc arena (``shared.bus.set_payload_buffers``), and the bus's
        warm-up and the first request's buffers took the heap a warm-up in setup had freed (perception's
        first real frame grew it by 17 MB). In a stack's first plan after ``up``, perception faulted
        1,150-1,900 fresh pages warmed here against 2,800-3,300 warmed in setup (seven ups each)."""

    async def teardown(self) -> None:
        """Release what :meth:`setup` took."""

    def health_details(self) -> dict[str, str]:
        """Extra health facts (model loaded, provider, cache size ...)."""
        return {}

    # ---- runtime ------------------------------------------------------------------------------------

    def handlers(self) -> dict[str, Callable[..., Any]]:
        found = {}
        for attr in dir(type(self)):
            fn = getattr(type(self), attr, None)
            method = getattr(fn, "__aft_method__", None)
            if method is not None:
                found[method] = getattr(self, attr)
        return found

    async def _health(self, request: HealthRequest, ctx: RequestContext) -> HealthReply:
        assert self.bus is not None
        stats = [ep.stats for ep in self.bus.endpoints.values() if not ep.key.endswith("/health")]
        return HealthReply(
            service=self.name, instance=self.bus_settings.instance, version=package_version(),
            status=self.status, uptime_s=time.monotonic() - self.started_at,
            inflight=sum(s.inflight for s in stats), queued=sum(s.queued for s in stats),
            served=sum(s.served for s in stats), errors=sum(s.errors for s in stats),
            loop_lag_ms=self.loop_lag_ms, rss_mb=psutil.Process().memory_info().rss / 2**20,
            details=self.health_details())

    async def _watch_loop_lag(self, period_s: float = 0.1) -> None:
        while True:
            t0 = time.monotonic()
            await asyncio.sleep(period_s)
            self.loop_lag_ms = max(0.0, (time.monotonic() - t0 - period_s) * 1000)

    def request_stop(self) -> None:
        if self.stop_event is not None:
            self.stop_event.set()

    async def run(self, stop: asyncio.Event | None = None, *, handle_signals: bool = True) -> None:
        """Join the bus, serve until ``stop`` is set (or SIGTERM/SIGINT, unless ``handle_signals`` is
        off: several services in one process leave the signals to it), then shut down cleanly."""
        self.stop_event = stop or asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT) if handle_signals else ():
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.request_stop)
        bus = await Bus.open(self.bus_settings, name=self.name)
        self.bus = bus
        lag = loop.create_task(self._watch_loop_lag())
        try:
            bus.serve(health(self.name), self._health)
            await self.setup()
            warm_s = await bus.warm_shared_memory()  # or its first large reply pays for the pool
            await self.warm_up()
            for method, fn in self.handlers().items():
                bus.serve(rpc(self.name, method), fn)
            bus.declare_alive(self.name)
            self.status = "ok"
            log.info("%s/%s serving on robot %s%s", self.name, self.bus_settings.instance, bus.robot,
                     "" if warm_s is None else f" (shared memory warmed in {warm_s * 1000:.0f} ms)")
            await self.stop_event.wait()
        finally:
            self.status = "stopping"
            lag.cancel()
            try:
                await self.teardown()
            finally:
                await bus.close()
                self.bus = None
                log.info("%s/%s stopped", self.name, self.bus_settings.instance)


S = TypeVar("S", bound=Service)


def bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The zenoh-python example flags every process of the project accepts."""
    parser.add_argument("--robot", help="robot name in the keys (AFT_ROBOT, default r1)")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="zenoh mode (AFT_MODE)")
    parser.add_argument("--connect", "-e", action="append", help="endpoint to dial, repeatable (AFT_CONNECT)")
    parser.add_argument("--listen", "-l", action="append", help="endpoint to listen on (AFT_LISTEN)")
    parser.add_argument("--config", "-c", dest="zenoh_config", help="zenoh JSON5 config (AFT_ZENOH_CONFIG)")
    parser.add_argument("--instance", help="instance name (AFT_INSTANCE, default random)")


def bus_settings_from_args(args: argparse.Namespace, model: type[BusSettings] = BusSettings) -> BusSettings:
    return load_settings(model, robot=args.robot, mode=args.mode, connect=args.connect,
                         listen=args.listen, zenoh_config=args.zenoh_config, instance=args.instance)


def setup_logging(level: str | None = None) -> None:
    logging.basicConfig(level=(level or os.environ.get("AFT_LOG_LEVEL", "INFO")).upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def run_service(cls: type[S], argv: list[str] | None = None) -> None:
    """``python -m services.<name>``: parse the bus flags, run the service until signalled."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{cls.name.replace('-', '_')}",
                                     description=(cls.__doc__ or "").strip().splitlines()[0])
    bus_arguments(parser)
    parser.add_argument("--log-level", default=None)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    service = cls(bus_settings_from_args(args, cls.bus_settings_model))
    asyncio.run(service.run())
