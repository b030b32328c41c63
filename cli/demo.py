"""``demo``: the README's main job on the embedded default (local stack on loopback)."""

from __future__ import annotations

import argparse
import asyncio
import sys

from shared.settings import free_port


def cmd_demo(args: argparse.Namespace) -> int:
    from cli.stack import LocalStack

    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{args.port or free_port()}")
    print(f"demo: starting the local stack on {stack.endpoint} (router + five services, peers, multicast off)")
    stack.start()
    try:
        status = asyncio.run(stack.wait_healthy(args.timeout))
    except (TimeoutError, RuntimeError) as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    finally:
        stack.stop()
    for service, state in status.items():
        print(f"demo: {service:<14} {state}")
    print("demo: all five services were healthy; stack stopped")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on the embedded default")
    p.add_argument("--port", type=int, default=None, help="router port (default: a free one)")
    p.add_argument("--timeout", type=float, default=180.0)
    p.set_defaults(func=cmd_demo)
