from __future__ import annotations

from typing import Annotated, ClassVar

import msgpack
import numpy as np
import pytest
from pydantic import Field

from shared.errors import ErrorCode
from shared.messages import (
    Array,
    CodecError,
    WireModel,
    _pack,
    array_to_wire,
    decode,
    encode,
    new_id,
)


class Cloud(WireModel):
    SCHEMA: ClassVar[str] = "aft.test.Cloud"
    points: Annotated[np.ndarray, Array("float32", (-1, 3), min_rows=1)]
    labels: Annotated[np.ndarray, Array("int32", (-1,))] | None = None
    width_m: float = Field(ge=0)


def test_round_trip_is_zero_copy_and_read_only():
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    msg, meta = decode(encode(Cloud(points=pts, width_m=0.02), deadline_ns=123), Cloud)
    np.testing.assert_array_equal(msg.points, pts)
    assert msg.points.base is not None and not msg.points.flags.writeable
    assert meta.schema == "aft.test.Cloud" and meta.version == 1 and meta.deadline_ns == 123


def test_schema_name_is_automatic_from_module_and_class():
    from shared.wire.common import HealthReply

    assert HealthReply.SCHEMA == "aft.common.HealthReply"


@pytest.mark.parametrize("bad, code", [
    (b"\xc1\xff\x00", ErrorCode.BAD_MESSAGE),
    (msgpack.packb([1, 2, 3]), ErrorCode.BAD_MESSAGE),
    (msgpack.packb({"schema": "aft.test.Cloud", "v": 1, "body": 7}), ErrorCode.BAD_MESSAGE),
    (msgpack.packb({"schema": "aft.test.Other", "v": 1, "body": {}}), ErrorCode.SCHEMA_MISMATCH),
    (msgpack.packb({"schema": "aft.test.Cloud", "v": 2, "body": {}}), ErrorCode.UNSUPPORTED_VERSION),
    (msgpack.packb({"schema": "aft.test.Cloud", "v": 1, "body": {"width_m": 1.0}}), ErrorCode.INVALID_ARGUMENT),
])
def test_bad_envelopes_get_codes(bad, code):
    with pytest.raises(CodecError) as err:
        decode(bad, Cloud)
    assert err.value.code == code


def _wire_cloud(points_wire: dict, width: float = 0.01) -> bytes:
    return msgpack.packb({"schema": "aft.test.Cloud", "v": 1, "body": {"points": points_wire, "width_m": width}},
                         use_bin_type=True)


def test_nan_and_inf_are_refused():
    pts = np.zeros((4, 3), np.float32)
    pts[2, 1] = np.nan
    with pytest.raises(CodecError, match="NaN") as err:
        decode(_wire_cloud(array_to_wire(pts)), Cloud)
    assert err.value.code == ErrorCode.INVALID_ARGUMENT
    with pytest.raises(CodecError):
        decode(_wire_cloud(array_to_wire(np.zeros((4, 3), np.float32)), width=float("inf")), Cloud)


@pytest.mark.parametrize("wire, match", [
    ({"dtype": "|O", "shape": [1], "data": b"\0" * 8}, "not allowed"),
    ({"dtype": "<c8", "shape": [1, 3], "data": b"\0" * 24}, "not allowed"),
    ({"dtype": "<f4", "shape": [2, 3], "data": b"\0" * 20}, "needs 24"),
    ({"dtype": "<f4", "shape": [2, 4], "data": b"\0" * 32}, "does not match"),
    ({"dtype": "<i4", "shape": [2, 3], "data": b"\0" * 24}, "where"),
    ({"dtype": "<f4", "shape": [0, 3], "data": b""}, "at least 1"),
    ({"dtype": "<f4", "shape": [-1, 3], "data": b""}, "non-negative"),
    ({"shape": [1, 3], "data": b""}, "map with dtype"),
])
def test_bad_arrays_are_refused(wire, match):
    with pytest.raises(CodecError, match=match):
        decode(_wire_cloud(wire), Cloud)


def test_other_byte_order_is_converted():
    pts = np.arange(6, dtype=">f4").reshape(2, 3)
    msg, _ = decode(_wire_cloud(array_to_wire(pts)), Cloud)
    assert msg.points.dtype == np.float32
    np.testing.assert_array_equal(msg.points, pts.astype(np.float32))


def test_oversize_payload_is_refused_before_unpacking():
    data = encode(Cloud(points=np.zeros((1000, 3), np.float32), width_m=0))
    with pytest.raises(CodecError) as err:
        decode(data, Cloud, max_bytes=1000)
    assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE


def test_unknown_fields_are_ignored_for_forward_compatibility():
    body = {"points": array_to_wire(np.zeros((1, 3), np.float32)), "width_m": 0.0, "new_field": [1, 2]}
    msg, _ = decode(msgpack.packb({"schema": "aft.test.Cloud", "v": 1, "body": body}), Cloud)
    assert msg.width_m == 0.0


def test_channel_registry_documents_every_key():
    from shared.channels import CHANNELS, SERVICES, describe, rpc

    table = describe("r1")
    for ch in CHANNELS:
        assert ch.key("r1") in table
    for service in SERVICES:
        assert rpc(service, "health").key("r1") == f"aft/r1/{service}/rpc/health"
    keys = [ch.key("r1") for ch in CHANNELS]
    assert len(keys) == len(set(keys)), "two channels share a key"


def test_message_ids_are_random_128_bit_hex():
    ids = {new_id() for _ in range(1000)}
    assert len(ids) == 1000
    assert all(len(i) == 32 and int(i, 16) >= 0 for i in ids)
    _, meta = decode(encode(Cloud(points=np.zeros((1, 3), np.float32), width_m=0.01)), Cloud)
    assert len(meta.id) == 32


@pytest.mark.parametrize("size", [0, 10, (1 << 16) - 1, 1 << 16, 240 * 1024])
def test_large_payloads_pack_exactly_as_msgpack_does(size):
    data = bytes(range(256)) * (size // 256) + bytes(size % 256)
    cloud = np.arange(3 * max(1, size // 12), dtype=np.float32).reshape(-1, 3)
    obj = {"schema": "s", "v": 1, "body": {"data": data, "points": array_to_wire(cloud), "items": [data, 1.5],
                                            "nested": {"deeper": {"data": data}, "n": None}}}
    assert _pack(obj) == msgpack.packb(obj, use_bin_type=True)
    msg, _ = decode(encode(Cloud(points=cloud, width_m=0.01)), Cloud)
    np.testing.assert_array_equal(msg.points, cloud)
