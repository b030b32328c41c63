"""Decoding within a channel's limits: msgpack bombs are refused at a cost linear in their size with
a small constant, envelope fields of the wrong type are ``BAD_MESSAGE``, forged array shapes are
``INVALID_ARGUMENT``; and what the limits allow still decodes."""

from __future__ import annotations

import time
import tracemalloc

import msgpack
import numpy as np
import pytest

from shared.channels import CHANNELS, RpcChannel, rpc
from shared.errors import ErrorCode
from shared.messages import DEFAULT_MAX_ITEMS, CodecError, decode, encode, unpack_bounded
from shared.wire.common import Echo, HealthRequest
from shared.wire.reasoner import ExemplarSummary, MatchRequest

#: An array of 33.5 M empty maps: 33.5 MB on the wire (under the 32 MiB of the frame channels),
#: about 2 GB of Python dicts if unpacked as it is.
MAPS_BOMB = b"\xdd" + (33_500_000).to_bytes(4, "big") + b"\x80" * 33_500_000
#: 4000 arrays of 4000 empty maps: 16 MB, each container well under msgpack's per-container limit.
NESTED_BOMB = b"\xdc" + (4000).to_bytes(2, "big") + (b"\xdc" + (4000).to_bytes(2, "big") + b"\x80" * 4000) * 4000
#: A million nested one-element arrays.
DEEP_BOMB = b"\x91" * 1_000_000 + b"\xc0"


def _decode_costs(data: bytes, **limits) -> tuple[CodecError, float, float]:
    """The error, seconds and peak traced MiB of decoding ``data`` as a health request."""
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(CodecError) as err:
            decode(data, HealthRequest, **limits)
        return err.value, time.perf_counter() - t0, tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("bomb", [MAPS_BOMB, NESTED_BOMB, DEEP_BOMB], ids=["maps", "nested", "deep"])
def test_bombs_are_refused_with_a_code_in_bounded_memory(bomb):
    error, seconds, peak_mib = _decode_costs(bomb, max_bytes=32 << 20)
    print(f"{len(bomb) / 1e6:.1f} MB bomb: {error.code} in {seconds * 1000:.1f} ms, peak {peak_mib:.1f} MiB traced")
    assert error.code in (ErrorCode.PAYLOAD_TOO_LARGE, ErrorCode.BAD_MESSAGE)
    # the item budget (65536 items, ~72 bytes each at most) bounds what is built: a few MiB, where the
    # unbounded unpacker builds 16 M dicts (~1 GiB) for the nested bomb
    assert peak_mib < 16


def test_the_item_budget_counts_across_containers():
    inner = [{}] * 200  # 401 items: 200 elements, 200 maps, the list itself
    with pytest.raises(CodecError) as err:
        unpack_bounded(msgpack.packb([inner] * 130), max_items=50_000)
    assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE and "50000" in err.value.message
    assert len(unpack_bounded(msgpack.packb([inner] * 120), max_items=50_000)) == 120


def test_strings_bins_and_ext_types_are_bounded():
    with pytest.raises(CodecError) as err:
        unpack_bounded(msgpack.packb({"s": "x" * 2000}), max_bytes=1000)
    assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE
    with pytest.raises(CodecError) as err:
        unpack_bounded(msgpack.packb(msgpack.ExtType(5, b"abc")))
    assert err.value.code == ErrorCode.BAD_MESSAGE


def _envelope(**fields) -> bytes:
    base = {"schema": HealthRequest.SCHEMA, "v": 1, "id": "ab", "ts_ns": 1, "deadline_ns": None, "src": "x",
            "body": {}}
    return msgpack.packb({**base, **fields})


@pytest.mark.parametrize("fields", [{"ts_ns": "soon"}, {"ts_ns": 1.5}, {"ts_ns": True}, {"deadline_ns": "x"},
                                    {"deadline_ns": [1]}, {"id": 7}, {"src": {"a": 1}}])
def test_envelope_fields_of_the_wrong_type_are_bad_messages(fields):
    with pytest.raises(CodecError) as err:
        decode(_envelope(**fields), HealthRequest)
    assert err.value.code == ErrorCode.BAD_MESSAGE


def test_a_missing_timestamp_is_tolerated():
    _, meta = decode(msgpack.packb({"schema": HealthRequest.SCHEMA, "v": 1, "body": {}}), HealthRequest)
    assert meta.ts_ns == 0 and meta.deadline_ns is None


@pytest.mark.parametrize("shape", [[2**63, 2**63], [2**64 - 1], [1] * 40, [True, 3]])
def test_forged_array_shapes_are_invalid_arguments(shape):
    body = {"data": b"", "values": {"dtype": "<f4", "shape": shape, "data": b"\0" * 12}}
    with pytest.raises(CodecError) as err:
        decode(msgpack.packb({"schema": Echo.SCHEMA, "v": 1, "body": body}), Echo)
    assert err.value.code == ErrorCode.INVALID_ARGUMENT


def test_every_channel_has_item_and_byte_limits():
    for ch in CHANNELS:
        assert ch.max_items >= 1024
        assert (ch.max_request_bytes if isinstance(ch, RpcChannel) else ch.max_bytes) > 0


def test_the_largest_legitimate_messages_fit_the_limits():
    """A match request with the most exemplars it may carry, and a 32 MiB-class array, decode."""
    exemplars = [ExemplarSummary(id=f"e{i}", object_class="mug", task="drink", part_names=["handle", "body"],
                                 human_parts=["handle"]) for i in range(500)]
    ch = rpc("llm-reasoner", "match")
    request, _ = decode(encode(MatchRequest(object_name="mug", task_text="drink", exemplars=exemplars)),
                        MatchRequest, max_bytes=ch.max_request_bytes, max_items=ch.max_items)
    assert len(request.exemplars) == 500
    values = np.zeros(7_000_000, np.float32)
    echo, _ = decode(encode(Echo(values=values)), Echo, max_bytes=32 << 20, max_items=DEFAULT_MAX_ITEMS)
    assert echo.values is not None and echo.values.shape == (7_000_000,)


async def test_streams_keep_order_across_large_messages_and_drop_oversize_ones(router_endpoint):
    """Large stream messages are decoded in a worker thread, in arrival order with the small ones;
    one over the channel's limit is counted invalid on zenoh's thread and never copied out."""
    import asyncio

    from shared.bus import OFFLOAD_BYTES, Bus
    from shared.channels import StreamChannel
    from shared.settings import BusSettings

    channel = StreamChannel("bench", "bounded", Echo, "test stream", max_bytes=4 << 20, queue_size=16)
    settings = BusSettings(mode="client", connect=[router_endpoint])
    async with await Bus.open(settings, "sub") as sub_bus, await Bus.open(settings, "pub") as pub_bus:
        sub = sub_bus.subscribe(channel)
        await asyncio.sleep(0.5)
        sizes = [10, 2 * OFFLOAD_BYTES, 10, 5 << 20, 3 * OFFLOAD_BYTES, 10]
        for i, n in enumerate(sizes):
            await pub_bus.publish(channel, Echo(data=bytes([i]) * n))
        got = []
        async with asyncio.timeout(20):
            while len(got) < len(sizes) - 1:
                msg, _ = await sub.queue.get()
                got.append(msg.data[0])
        assert got == [0, 1, 2, 4, 5]  # the 5 MiB message (3) is over the 4 MiB limit
        assert sub.invalid == 1 and sub.dropped == 0
