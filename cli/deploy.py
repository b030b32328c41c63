"""``health``: ask one service's ``health`` RPC, as container health checks and operators do.

Exit codes: 0 the service answered ``ok``; 1 it answered another status (``starting``,
``stopping``); 2 nobody answered (bus unreachable, service missing, timeout, bad reply). The bus is
joined as a client, from ``--config`` / ``AFT_ZENOH_CONFIG`` (TLS certificates and the router
endpoint) and ``--endpoint`` / ``AFT_CONNECT``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys

from shared.channels import SERVICES
from shared.settings import BusSettings, load_settings

EXIT_OK, EXIT_NOT_OK, EXIT_NO_ANSWER = 0, 1, 2


def health_settings(endpoint: str | None, config: str | None, robot: str | None, timeout_s: float) -> BusSettings:
    """Client settings of a one-shot probe: flags over ``AFT_*`` over the config file."""
    return load_settings(BusSettings, mode="client", connect=[endpoint] if endpoint else None, zenoh_config=config,
                         robot=robot, instance=f"health-{os.getpid()}", connect_timeout_s=timeout_s)


async def probe(settings: BusSettings, service: str, timeout_s: float) -> dict[str, object]:
    """The service's :class:`~shared.wire.common.HealthReply` as a dict; raises ``BusError`` or
    ``zenoh.ZError`` (router unreachable)."""
    from shared.bus import Bus
    from shared.channels import health
    from shared.wire.common import HealthRequest

    async with await Bus.open(settings, name="health") as bus:
        reply = await bus.call(health(service), HealthRequest(), timeout_s=timeout_s)
    return reply.model_dump(mode="json")


def cmd_health(args: argparse.Namespace) -> int:
    settings = health_settings(args.endpoint, args.config, args.robot, args.timeout)
    try:
        reply = asyncio.run(probe(settings, args.service, args.timeout))
    except Exception as exc:  # BusError, or zenoh's ZError when the router cannot be reached
        print(f"{args.service}: no answer: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    if args.json:
        print(json.dumps(reply))
    else:
        print(f"{args.service} {reply['status']} instance={reply['instance']} version={reply['version']} "
              f"uptime={reply['uptime_s']:.0f}s rss={reply['rss_mb']:.0f}MB inflight={reply['inflight']}")
    return EXIT_OK if reply["status"] == "ok" else EXIT_NOT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("health", help="one service's health RPC; exit 0 ok, 1 not ok, 2 no answer")
    p.add_argument("service", choices=SERVICES)
    p.add_argument("--endpoint", "-e", help="router endpoint (default: the config's, AFT_CONNECT, tcp/127.0.0.1:7447)")
    p.add_argument("--config", "-c", help="zenoh JSON5 config, e.g. deploy/onboard-tls.json5 (AFT_ZENOH_CONFIG)")
    p.add_argument("--robot", help="robot name in the keys (AFT_ROBOT, default r1)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to connect and to wait for the answer")
    p.add_argument("--json", action="store_true", help="print the whole health reply as JSON")
    p.set_defaults(func=cmd_health)
