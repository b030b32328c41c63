"""A test server process: echo, slow and failing methods, liveliness token ``bench/<instance>``."""

from __future__ import annotations

import argparse
import asyncio
import signal
from typing import ClassVar

from shared.bus import Bus, RequestContext, ServiceError
from shared.channels import BENCH_ECHO, RpcChannel
from shared.messages import WireModel
from shared.service import bus_arguments, bus_settings_from_args
from shared.wire.common import Echo


class Sleep(WireModel):
    SCHEMA: ClassVar[str] = "aft.test.Sleep"
    seconds: float


SLOW = RpcChannel("bench", "slow", Sleep, Echo, "sleep then answer", timeout_s=5.0)
FAIL = RpcChannel("bench", "fail", Echo, Echo, "always a coded error")
SMALL = RpcChannel("bench", "small", Echo, Echo, "echo with a 64 KiB request limit", max_request_bytes=64 * 1024)


async def echo(request: Echo, ctx: RequestContext) -> Echo:
    return request


async def slow(request: Sleep, ctx: RequestContext) -> Echo:
    await asyncio.sleep(request.seconds)
    return Echo(data=b"slept")


async def fail(request: Echo, ctx: RequestContext) -> Echo:
    raise ServiceError("NOT_FOUND", "no such thing", details={"asked": request.data.decode()})


async def main(args: argparse.Namespace) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with await Bus.open(bus_settings_from_args(args), name="bench") as bus:
        bus.serve(BENCH_ECHO, echo)
        bus.serve(SLOW, slow)
        bus.serve(FAIL, fail)
        bus.serve(SMALL, echo)
        bus.declare_alive("bench")
        print("ready", flush=True)
        await stop.wait()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    bus_arguments(parser)
    asyncio.run(main(parser.parse_args()))
