"""A latest-only subscription decodes a large message when it is taken: one a newer one replaced never is."""

from __future__ import annotations

import asyncio
import time

from shared.bus import OFFLOAD_BYTES, Bus
from shared.channels import StreamChannel
from shared.settings import BusSettings
from shared.wire.common import Echo

CHANNEL = StreamChannel("bench", "latest", Echo, "test stream", latest_only=True, max_bytes=4 << 20)
GARBAGE = b"\xc1" * OFFLOAD_BYTES  # not msgpack, and large enough to be held undecoded


async def _until(condition, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


async def test_a_replaced_message_is_never_decoded_and_a_bad_one_is_counted_when_taken(router_endpoint):
    settings = BusSettings(mode="client", connect=[router_endpoint])
    async with await Bus.open(settings, "sub") as sub_bus, await Bus.open(settings, "pub") as pub_bus:
        sub = sub_bus.subscribe(CHANNEL)
        key = CHANNEL.key(pub_bus.robot)
        await asyncio.sleep(0.5)
        pub_bus.session.put(key, GARBAGE)
        await pub_bus.publish(CHANNEL, Echo(data=b"newest", values=None))
        await _until(lambda: sub.dropped == 1)  # the garbage, replaced before anyone took it
        msg, _ = await asyncio.wait_for(anext(sub), 5.0)
        assert msg.data == b"newest" and sub.invalid == 0

        pub_bus.session.put(key, GARBAGE)
        await _until(lambda: sub.queue.qsize() == 1)
        assert sub.invalid == 0  # held, not yet decoded
        taking = asyncio.ensure_future(anext(sub))
        await _until(lambda: sub.invalid == 1)  # decoded when taken: refused, and the taker waits on
        assert not taking.done()
        await pub_bus.publish(CHANNEL, Echo(data=b"next"))
        msg, _ = await asyncio.wait_for(taking, 5.0)
        assert msg.data == b"next" and sub.dropped == 1
