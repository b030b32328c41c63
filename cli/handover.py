"""``handover``: the whole behaviour tree in sim — command the robot bridge, follow its events."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time

import numpy as np

#: ``handover`` exit codes (README): 0 handed over, 1 aborted or timed out, 3 refused because no grasp
#: leaves the person's part free (``--allow-compromise`` hands it over anyway).
EXIT_FAILED = 1
EXIT_NOT_TASK_COMPLIANT = 3


#: How long the bridge's signed outcome event may trail its ``status`` reply, s.
CONFIRM_TIMEOUT_S = 3.0
#: Status replies in a row that fail verification before ``handover`` gives up (a bridge without
#: its signing key, or a key mismatch): about 5 s of polling.
MAX_UNVERIFIED_STATUS = 25


def bridge_verifier(bus, key: str | None = None):
    """A verifier of the bridge's events: the public key ``key`` (a PEM file), else that of the local
    stack the bus dialled (:func:`cli.stack.stack_keys_dir`); with neither, one that refuses them all."""
    from cli.stack import stack_keys_dir
    from shared.signing import Verifier

    if key is None:
        local = [stack_keys_dir(e) / "bridge-ed25519.pub" for e in (bus.settings.connect or [])]
        key = next((str(p) for p in local if p.is_file()), None)
    return Verifier.from_files([key] if key else [])


async def run_handover(bus, frame, object_name: str, task: str, *, person: list[float] | None = None,
                       timeout_s: float = 300.0, on_event=None, verifier=None,
                       allow_compromise: bool = False) -> dict:
    """Command one handover on the bridge and wait (bounded) until it succeeds or aborts.

    Events count only when signed by the bridge (``verifier``, default :func:`bridge_verifier`); the
    others are listed in ``rejected_events`` with the reason. With a bridge key, a ``status`` reply
    counts only when the bridge signed it as the answer to that very request (others are polled past
    and listed too). The outcome the bridge's ``status`` reports must be confirmed by its signed
    ``handover`` event, else the state is ``unconfirmed``.
    Returns ``{"state", "reason", "handover_id", "events": [...], "rejected_events": [...],
    "duration_s"}``.
    """
    from shared.channels import rpc, stream
    from shared.signing import SignatureError
    from shared.wire.bridge import BridgeStatusRequest, HandoverRequest

    verifier = verifier or bridge_verifier(bus)

    events = bus.subscribe(stream("robot-bridge", "events"), queue_size=4096)
    await asyncio.sleep(0.2)  # let the subscription reach the bridge
    t0 = time.monotonic()
    reply = await bus.call(rpc("robot-bridge", "handover"), HandoverRequest(
        object_name=object_name, task=task, frame=frame,
        person_position_world=None if person is None else np.asarray(person, dtype=np.float64),
        allow_compromise=allow_compromise))
    seen: list[dict] = []
    rejected: list[dict] = []

    def drain() -> None:
        while not events.queue.empty():
            event, meta = events.queue.get_nowait()
            try:
                verifier.verify(event)
            except SignatureError as exc:
                rejected.append({"seq": event.seq, "kind": event.kind, "status": event.status, "src": meta.src,
                                 "code": str(exc.code), "reason": exc.message})
                if on_event:
                    on_event(event, exc)
                continue
            if event.handover_id in ("", reply.handover_id):
                seen.append(event.model_dump(mode="json", exclude={"signature"}))
                if on_event:
                    on_event(event, None)

    def confirmed(state: str) -> bool:  # the bridge's own signed word on the outcome
        return any(e["kind"] == "handover" and e["status"] == state and e["handover_id"] == reply.handover_id
                   for e in seen)

    status = None
    unverified = 0  # status replies in a row that failed verification
    while time.monotonic() - t0 < timeout_s and unverified < MAX_UNVERIFIED_STATUS:
        drain()
        answer, meta = await bus.call_with_meta(rpc("robot-bridge", "status"),
                                                BridgeStatusRequest(handover_id=reply.handover_id))
        try:
            if verifier.keys:  # without a key, the outcome ends unconfirmed below
                verifier.verify(answer, answers=meta.id)
            status, unverified = answer, 0
        except SignatureError as exc:
            unverified += 1
            rejected.append({"kind": "status", "status": answer.state, "src": meta.src, "code": str(exc.code),
                             "reason": exc.message})
        if status is not None and status.state in ("succeeded", "aborted"):
            break
        await asyncio.sleep(0.2)
    state = status.state if status else "unknown"
    if unverified >= MAX_UNVERIFIED_STATUS:
        state, reason = "unconfirmed", (f"{unverified} status replies in a row not signed by the bridge's key "
                                        f"({rejected[-1]['code']}): is the bridge's AFT_BRIDGE_SIGNING_KEY the "
                                        f"pair of --bridge-key?")
    elif state not in ("succeeded", "aborted"):
        state, reason = "timeout", f"no outcome after {timeout_s:g} s"
    else:
        reason = status.reason
        deadline = time.monotonic() + CONFIRM_TIMEOUT_S
        while not confirmed(state) and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            drain()
        if not confirmed(state):
            why = "" if verifier.keys else " (no bridge key to verify events with: --bridge-key)"
            state, reason = "unconfirmed", (f"the bridge reported {state!r} but no event signed by it says so "
                                            f"within {CONFIRM_TIMEOUT_S:g} s{why}")
    return {"handover_id": reply.handover_id, "state": state, "reason": reason,
            "duration_s": round(time.monotonic() - t0, 2), "events": seen, "rejected_events": rejected}


def cmd_handover(args: argparse.Namespace) -> int:
    from cli.frames import frame_from_args
    from cli.plan import EXIT_PIPELINE_FAILED, run_reported, stack_bus
    from cli.rerun_view import close_recording, log_event, open_frame_view

    view = None

    def show(event, refused) -> None:
        if refused is None and view is not None:
            log_event(view, event)
        if args.json:
            return
        if refused is not None:
            if refused.code != ErrorCode.SIGNATURE_NO_TRUSTED_KEY:  # that one is said once, in the outcome
                print(f"  [rejected {event.kind} event {event.status!r}: {refused.code}: {refused.message}]",
                      flush=True)
        else:
            print(f"  [{event.kind}] {event.node} {event.status} {event.message}".rstrip(), flush=True)

    async def run() -> dict:
        nonlocal view
        frame = frame_from_args(args)
        view = open_frame_view(args, frame)
        async with stack_bus(args.endpoint, args.robot) as bus:
            return await run_handover(bus, frame, args.object, args.task, person=args.person,
                                      timeout_s=args.timeout, on_event=show,
                                      verifier=bridge_verifier(bus, args.bridge_key),
                                      allow_compromise=args.allow_compromise)

    try:
        outcome = run_reported("handover", lambda: asyncio.run(run()))
    finally:
        if view is not None:
            close_recording(view)
    if outcome is None:
        return EXIT_PIPELINE_FAILED
    if args.json:
        print(json.dumps(outcome))
    else:
        print(f"handover {outcome['handover_id']}: {outcome['state']} after {outcome['duration_s']} s"
              + (f" ({outcome['reason']})" if outcome["reason"] else ""))
    if outcome["state"] == "succeeded":
        return 0
    from shared.errors import ErrorCode

    return EXIT_NOT_TASK_COMPLIANT if ErrorCode.NOT_TASK_COMPLIANT in (outcome["reason"] or "") else EXIT_FAILED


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
    p.add_argument("--bridge-key", default=os.environ.get("AFT_HANDOVER_BRIDGE_KEY"),
                   help="the bridge's public key (PEM) its events are verified with (AFT_HANDOVER_BRIDGE_KEY; "
                        "default: the local stack's)")
    add_view_arguments(p)
    p.add_argument("--endpoint", default=LOCAL_ENDPOINT, help=f"router of a running stack (default {LOCAL_ENDPOINT})")
    p.add_argument("--robot", default="r1", help="robot name in the bus keys (default r1)")
    p.set_defaults(func=cmd_handover)
