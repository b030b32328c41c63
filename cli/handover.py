"""``handover``: the whole behaviour tree in sim — command the robot bridge, follow its events."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time

import numpy as np

#: ``handover`` exit codes (README): 0 handed over, 1 aborted or timed out, 3 refused because no grasp
#: leaves the person's part free (``--allow-compromise`` hands it over anyway).
EXIT_FAILED = 1
EXIT_NOT_TASK_COMPLIANT = 3


async def run_handover(bus, frame, object_name: str, task: str, *, person: list[float] | None = None,
                       timeout_s: float = 300.0, on_event=None, allow_compromise: bool = False) -> dict:
    """Command one handover on the bridge and wait (bounded) until it succeeds or aborts.

    Returns ``{"state", "reason", "handover_id", "events": [...], "duration_s"}``.
    """
    from shared.channels import rpc, stream
    from shared.wire.bridge import BridgeStatusRequest, HandoverRequest

    events = bus.subscribe(stream("robot-bridge", "events"), queue_size=4096)
    await asyncio.sleep(0.2)  # let the subscription reach the bridge
    t0 = time.monotonic()
    reply = await bus.call(rpc("robot-bridge", "handover"), HandoverRequest(
        object_name=object_name, task=task, frame=frame,
        person_position_world=None if person is None else np.asarray(person, dtype=np.float64),
        allow_compromise=allow_compromise))
    seen: list[dict] = []
    status = None
    while time.monotonic() - t0 < timeout_s:
        while not events.queue.empty():
            event, _ = events.queue.get_nowait()
            if event.handover_id in ("", reply.handover_id):
                seen.append(event.model_dump(mode="json"))
                if on_event:
                    on_event(event)
        status = await bus.call(rpc("robot-bridge", "status"), BridgeStatusRequest(handover_id=reply.handover_id))
        if status.state in ("succeeded", "aborted"):
            break
        await asyncio.sleep(0.2)
    state = status.state if status else "unknown"
    if state not in ("succeeded", "aborted"):
        state, reason = "timeout", f"no outcome after {timeout_s:g} s"
    else:
        reason = status.reason
    return {"handover_id": reply.handover_id, "state": state, "reason": reason,
            "duration_s": round(time.monotonic() - t0, 2), "events": seen}


def cmd_handover(args: argparse.Namespace) -> int:
    from cli.frames import frame_from_args
    from cli.plan import failure_line, stack_bus
    from cli.rerun_view import close_recording, log_event, open_frame_view

    view = None

    def show(event) -> None:
        if view is not None:
            log_event(view, event)
        if not args.json:
            print(f"  [{event.kind}] {event.node} {event.status} {event.message}".rstrip(), flush=True)

    async def run() -> dict:
        async with stack_bus(args.endpoint, args.robot) as bus:
            return await run_handover(bus, frame, args.object, args.task, person=args.person,
                                      timeout_s=args.timeout, on_event=show, allow_compromise=args.allow_compromise)

    try:
        frame = frame_from_args(args)
        view = open_frame_view(args, frame)
        outcome = asyncio.run(run())
    except Exception as exc:
        line = failure_line("handover", exc)
        if line is None:
            raise
        print(line, file=sys.stderr)
        return 2
    finally:
        if view is not None:
            close_recording(view)
    if args.json:
        print(json.dumps(outcome))
    else:
        print(f"handover {outcome['handover_id']}: {outcome['state']} after {outcome['duration_s']} s"
              + (f" ({outcome['reason']})" if outcome["reason"] else ""))
    if outcome["state"] == "succeeded":
        return 0
    from services.robot_bridge.tree import NOT_TASK_COMPLIANT

    return EXIT_NOT_TASK_COMPLIANT if NOT_TASK_COMPLIANT in (outcome["reason"] or "") else EXIT_FAILED


def register(sub: argparse._SubParsersAction) -> None:
    from cli.frames import add_input_arguments
    from cli.rerun_view import add_view_arguments
    from cli.stack import LOCAL_ENDPOINT

    p = sub.add_parser("handover", help="run the whole handover behaviour tree (sim by default)")
    add_input_arguments(p)
    p.add_argument("--object", required=True, help='the object to hand over, e.g. "mug"')
    p.add_argument("--task", required=True, help='what the person will do with it, e.g. "drink some tea"')
    p.add_argument("--person", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="where the person stands, in panda_link0 (m)")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the outcome (default 300)")
    p.add_argument("--allow-compromise", action="store_true",
                   help="hand over even when no grasp leaves the person's part free (says which part the robot holds)")
    p.add_argument("--json", action="store_true", help="print the outcome and its events as JSON")
    add_view_arguments(p)
    p.add_argument("--endpoint", default=LOCAL_ENDPOINT, help=f"router of a running stack (default {LOCAL_ENDPOINT})")
    p.add_argument("--robot", default="r1", help="robot name in the bus keys (default r1)")
    p.set_defaults(func=cmd_handover)
