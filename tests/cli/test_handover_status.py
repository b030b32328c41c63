"""``handover`` believes a ``status`` reply only when the bridge signed it as the answer to that very
request: a forged reply (no signature, another key) or a signed one replayed for another request is
polled past and listed, and the outcome comes from the bridge's own word."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator

import numpy as np

from cli.handover import run_handover
from shared.bus import Bus, RequestContext
from shared.channels import rpc, stream
from shared.messages import new_id
from shared.signing import Signer, Verifier
from shared.wire.bridge import BridgeEvent, BridgeStatusReply, BridgeStatusRequest, HandoverReply, HandoverRequest
from tests.helpers import client_settings, peer_settings
from tests.robot_bridge.conftest import tiny_frame
from tests.robot_bridge.scripted import BRIDGE_PUBLIC_KEY, BRIDGE_SIGNING_KEY


@contextlib.asynccontextmanager
async def bridge_double(router_endpoint: str, status) -> AsyncIterator[tuple[Bus, Bus]]:
    """A bridge that accepts handover ``h1`` and answers ``status`` with ``status``, and a CLI bus."""
    async def handover(request: HandoverRequest, ctx: RequestContext) -> HandoverReply:
        return HandoverReply(accepted=True, handover_id="h1")

    async with await Bus.open(peer_settings(router_endpoint), "robot-bridge") as bridge, \
            await Bus.open(client_settings(router_endpoint), "cli") as cli:
        bridge.serve(rpc("robot-bridge", "status"), status)
        bridge.serve(rpc("robot-bridge", "handover"), handover)
        await asyncio.sleep(0.3)  # let the queryables reach the router
        yield bridge, cli


async def test_forged_and_replayed_status_replies_are_not_believed(router_endpoint):
    bridge_key, impostor_key = Signer.from_file(BRIDGE_SIGNING_KEY), Signer.generate()
    asked: list[str] = []

    def reply(state: str) -> BridgeStatusReply:
        return BridgeStatusReply(state=state, handover_id="h1", driver="sim", q=np.zeros(7), gripper_width_m=0.0,
                                 holding=False, motion="idle")

    async def status(request: BridgeStatusRequest, ctx: RequestContext) -> BridgeStatusReply:
        asked.append(ctx.meta.id)
        forged = {1: reply("succeeded"),  # unsigned
                  2: impostor_key.signed(reply("succeeded"), valid_for_s=5.0, request_id=ctx.meta.id),
                  3: bridge_key.signed(reply("succeeded"), valid_for_s=5.0, request_id=new_id())}  # replayed
        if len(asked) in forged:
            return forged[len(asked)]
        if len(asked) == 4:
            await bridge.publish(stream("robot-bridge", "events"), bridge_key.signed(BridgeEvent(
                seq=1, t_ns=time.time_ns(), kind="handover", handover_id="h1", status="aborted"), valid_for_s=5.0))
        return bridge_key.signed(reply("aborted"), valid_for_s=5.0, request_id=ctx.meta.id)

    async with bridge_double(router_endpoint, status) as (bridge, cli):
        outcome = await run_handover(cli, tiny_frame(), "mug", "drink", timeout_s=20.0,
                                     verifier=Verifier.from_files([BRIDGE_PUBLIC_KEY]))
    assert outcome["state"] == "aborted", outcome  # not the forged "succeeded"
    refused = [(r["kind"], r["status"], r["code"]) for r in outcome["rejected_events"]]
    assert refused == [("status", "succeeded", "SIGNATURE_MISSING"), ("status", "succeeded", "SIGNATURE_UNKNOWN_KEY"),
                       ("status", "succeeded", "SIGNATURE_WRONG_REQUEST")], refused


async def test_a_bridge_that_does_not_sign_its_status_ends_unconfirmed_in_seconds(router_endpoint):
    async def status(request: BridgeStatusRequest, ctx: RequestContext) -> BridgeStatusReply:
        return BridgeStatusReply(state="running", handover_id="h1", driver="sim", q=np.zeros(7), gripper_width_m=0.0,
                                 holding=False, motion="moving")

    async with bridge_double(router_endpoint, status) as (_, cli):
        outcome = await run_handover(cli, tiny_frame(), "mug", "drink", timeout_s=60.0,
                                     verifier=Verifier.from_files([BRIDGE_PUBLIC_KEY]))
    assert outcome["state"] == "unconfirmed" and "SIGNATURE_MISSING" in outcome["reason"], outcome
    assert outcome["duration_s"] < 30.0  # about 25 polls, not the 60 s timeout
