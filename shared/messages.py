"""Wire models and the msgpack codec.

Every message is a pydantic v2 model subclassing :class:`WireModel`, with a schema name and a major
version. On the wire a message is a msgpack map (the *envelope*)::

    {"schema": "aft.perception.SegmentRequest", "v": 1, "id": "<hex>", "ts_ns": int,
     "deadline_ns": int | None, "src": "service/instance", "body": {...fields...}}

numpy arrays travel as ``{"dtype": "<f4", "shape": [N, 3], "data": <bytes>}`` and decode as a
read-only zero-copy view on the received bytes. Object, void, string and complex dtypes are refused.
Array fields declare their dtype, shape (``-1`` = any) and whether values must be finite.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ConfigDict, GetCoreSchemaHandler, GetJsonSchemaHandler, ValidationError
from pydantic_core import PydanticCustomError, core_schema

from shared.errors import CodedError, ErrorCode

_REFUSED_KINDS = frozenset("OVSUcMm")
_MAX_NDIM = 32


class CodecError(CodedError):
    """A message could not be decoded or validated; carries the code to reply with."""


# --------------------------------------------------------------------------------------------------
# numpy arrays
# --------------------------------------------------------------------------------------------------


def array_to_wire(a: np.ndarray) -> dict[str, Any]:
    """``(any) ndarray -> {dtype, shape, data}``; C-contiguous bytes, explicit byte order."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def array_from_wire(obj: Any) -> np.ndarray:
    """Decode ``{dtype, shape, data}`` into a read-only view on ``data`` (no copy)."""
    if not isinstance(obj, dict) or not {"dtype", "shape", "data"} <= obj.keys():
        raise ValueError("array must be a map with dtype, shape and data")
    try:
        dtype = np.dtype(obj["dtype"])
    except TypeError as exc:
        raise ValueError(f"unknown dtype {obj['dtype']!r}") from exc
    if dtype.kind in _REFUSED_KINDS or dtype.hasobject:
        raise ValueError(f"dtype {dtype.str} is not allowed on the wire")
    shape = obj["shape"]
    if (not isinstance(shape, list | tuple) or len(shape) > _MAX_NDIM
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
        raise ValueError(f"shape must be a list of at most {_MAX_NDIM} non-negative ints")
    data = obj["data"]
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ValueError("array data must be bytes")
    n = math.prod(shape)  # exact: a forged shape cannot overflow into a match
    if n * dtype.itemsize != len(data):
        raise ValueError(f"array data has {len(data)} bytes, shape {list(shape)} of {dtype.str} needs "
                         f"{n * dtype.itemsize}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


@dataclass(frozen=True)
class Array:
    """Annotation for an ndarray field: ``Annotated[np.ndarray, Array("float32", (-1, 3))]``.

    ``shape`` entries of ``-1`` match any size; ``None`` allows any rank. ``finite`` refuses NaN/inf.
    ``max_elems`` bounds the element count. Arrays of the same kind and size but another byte order
    are converted; anything else of a different dtype is refused.
    """

    dtype: str
    shape: tuple[int, ...] | None = None
    finite: bool = True
    max_elems: int = 50_000_000
    min_rows: int = 0

    def validate(self, value: Any) -> np.ndarray:
        expected = np.dtype(self.dtype)
        if isinstance(value, np.ndarray):
            a = value
            if a.dtype != expected:
                if not np.can_cast(a.dtype, expected, casting="same_kind"):
                    raise PydanticCustomError("array_dtype", "dtype {got} cannot become {want}",
                                              {"got": a.dtype.str, "want": expected.str})
                a = a.astype(expected)
        else:
            try:
                a = array_from_wire(value)
            except ValueError as exc:
                raise PydanticCustomError("array_wire", "{msg}", {"msg": str(exc)}) from None
            if a.dtype != expected:
                if a.dtype.kind != expected.kind or a.dtype.itemsize != expected.itemsize:
                    raise PydanticCustomError("array_dtype", "dtype {got} where {want} is expected",
                                              {"got": a.dtype.str, "want": expected.str})
                a = a.astype(expected)
        if a.size > self.max_elems:
            raise PydanticCustomError("array_size", "array of {n} elements exceeds {m}",
                                      {"n": a.size, "m": self.max_elems})
        if self.shape is not None:
            ok = a.ndim == len(self.shape) and all(w in (-1, g) for w, g in zip(self.shape, a.shape,
                                                                                 strict=True))
            if not ok:
                raise PydanticCustomError("array_shape", "shape {got} does not match {want}",
                                          {"got": list(a.shape), "want": list(self.shape)})
        if a.ndim and a.shape[0] < self.min_rows:
            raise PydanticCustomError("array_rows", "{n} rows, at least {m} needed",
                                      {"n": a.shape[0], "m": self.min_rows})
        if self.finite and a.dtype.kind == "f" and a.size and not np.isfinite(a).all():
            raise PydanticCustomError("array_finite", "array holds NaN or inf values")
        return a

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> Any:
        return core_schema.no_info_plain_validator_function(
            self.validate,
            serialization=core_schema.plain_serializer_function_ser_schema(array_to_wire),
        )

    def __get_pydantic_json_schema__(self, schema: Any, handler: GetJsonSchemaHandler) -> dict[str, Any]:
        shape = "any" if self.shape is None else "x".join("N" if s == -1 else str(s) for s in self.shape)
        return {"type": "object", "title": "ndarray",
                "description": f"ndarray {self.dtype} shape {shape}{' finite' if self.finite else ''}",
                "properties": {"dtype": {"type": "string"}, "shape": {"type": "array"},
                               "data": {"type": "string", "format": "binary"}}}


# --------------------------------------------------------------------------------------------------
# models and envelope
# --------------------------------------------------------------------------------------------------


class WireModel(BaseModel):
    """Base of every message: a schema name, a major version, strict-ish validation.

    Unknown fields are ignored (tolerant reader); floats must be finite.
    """

    model_config = ConfigDict(extra="ignore", arbitrary_types_allowed=True, allow_inf_nan=False)

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "SCHEMA" not in cls.__dict__:
            cls.SCHEMA = f"aft.{cls.__module__.rsplit('.', 1)[-1]}.{cls.__name__}"


class ErrorReply(WireModel):
    """Body of every error reply (``reply_err``)."""

    SCHEMA: ClassVar[str] = "aft.Error"
    code: str
    message: str
    retryable: bool = False
    details: dict[str, Any] = {}


def new_id() -> str:
    """A random 128-bit message id in hex (what ``uuid4().hex`` gives, without building a UUID)."""
    return os.urandom(16).hex()


@dataclass
class Meta:
    """Envelope metadata of a decoded message."""

    schema: str
    version: int
    id: str = field(default_factory=new_id)
    ts_ns: int = field(default_factory=time.time_ns)
    deadline_ns: int | None = None
    src: str = ""

    def remaining_s(self) -> float | None:
        """Seconds left until the deadline (wall clock), or ``None`` if there is none."""
        if self.deadline_ns is None:
            return None
        return (self.deadline_ns - time.time_ns()) / 1e9


M = TypeVar("M", bound=WireModel)


def encode(msg: WireModel, *, id: str | None = None, deadline_ns: int | None = None, src: str = "") -> bytes:
    """Pack ``msg`` in its envelope."""
    envelope = {
        "schema": msg.SCHEMA,
        "v": msg.VERSION,
        "id": id or new_id(),
        "ts_ns": time.time_ns(),
        "deadline_ns": deadline_ns,
        "src": src,
        "body": msg.model_dump(mode="python"),
    }
    return _pack(envelope)


_local = threading.local()


def _packer() -> msgpack.Packer:
    """A per-thread reusable packer: ``packb`` regrows its buffer on every call (10x slower at 240 KB)."""
    packer = getattr(_local, "packer", None)
    if packer is None:
        packer = _local.packer = msgpack.Packer(use_bin_type=True, autoreset=True)
    return packer


#: Bytes values at least this long are joined into the packed message as they are, instead of going
#: through the packer's buffer first: one copy of a large payload instead of two. (At 2**16 bytes and
#: more msgpack's own encoding of them is always bin 32.)
_JOIN_MIN_BYTES = 1 << 16


def _pack(obj: dict[str, Any]) -> bytes:
    """msgpack of ``obj``, byte for byte what ``Packer.pack`` gives; large bytes in (nested) maps are
    copied once, by the final join."""
    packer = _packer()
    if not _has_large_bytes(obj):
        return packer.pack(obj)
    parts: list[bytes] = []
    _pack_map(obj, parts, packer)
    return b"".join(parts)


def _has_large_bytes(obj: dict[str, Any]) -> bool:
    return any((isinstance(v, bytes) and len(v) >= _JOIN_MIN_BYTES) or (isinstance(v, dict) and _has_large_bytes(v))
               for v in obj.values())


def _pack_map(obj: dict[str, Any], parts: list[bytes], packer: msgpack.Packer) -> None:
    parts.append(packer.pack_map_header(len(obj)))
    for key, value in obj.items():
        parts.append(packer.pack(key))
        if isinstance(value, bytes) and len(value) >= _JOIN_MIN_BYTES:
            parts += (b"\xc6" + len(value).to_bytes(4, "big"), value)  # msgpack bin 32 header, then the bytes
        elif isinstance(value, dict):
            _pack_map(value, parts, packer)
        else:
            parts.append(packer.pack(value))


#: Items (array elements plus map entries, counted over the whole message) a message may hold unless
#: its channel says otherwise; with bin/str copied once, this bounds what decoding N bytes allocates
#: to about N bytes plus ``max_items`` Python objects (~72 bytes each at most: a small dict and its
#: reference), whatever the nesting.
DEFAULT_MAX_ITEMS = 1 << 16


class _ItemBudget:
    """msgpack hooks that count every decoded array element and map entry and stop the unpacker once
    ``left`` is spent: msgpack's own ``max_array_len``/``max_map_len`` bound one container, not an
    array of 4096 arrays of 4096 empty maps."""

    __slots__ = ("left", "limit")

    def __init__(self, limit: int) -> None:
        self.left = self.limit = limit

    def _spend(self, n: int) -> None:
        self.left -= n + 1
        if self.left < 0:
            raise _TooManyItems(self.limit)

    def list_hook(self, items: list[Any]) -> list[Any]:
        self._spend(len(items))
        return items

    def object_hook(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._spend(len(obj))
        return obj


class _TooManyItems(Exception):
    def __init__(self, limit: int) -> None:
        super().__init__(f"more than {limit} items (array elements + map entries)")
        self.limit = limit


def check_size(n_bytes: int, max_bytes: int) -> None:
    """Raise ``PAYLOAD_TOO_LARGE`` for a message of ``n_bytes`` over ``max_bytes`` (before any decoding)."""
    if n_bytes > max_bytes:
        raise CodecError(ErrorCode.PAYLOAD_TOO_LARGE, f"{n_bytes} bytes exceeds the limit of {max_bytes}",
                         {"bytes": n_bytes, "limit": max_bytes})


def unpack_bounded(data: bytes, *, max_bytes: int | None = None, max_items: int = DEFAULT_MAX_ITEMS) -> Any:
    """msgpack of ``data`` decoded within limits: ``data`` no longer than ``max_bytes``, no str or bin
    longer than that, no ext types, at most ``max_items`` array elements and map entries in all
    (nesting is bounded by msgpack itself); raises :class:`CodecError` (``PAYLOAD_TOO_LARGE`` or
    ``BAD_MESSAGE``)."""
    limit = len(data) if max_bytes is None else max_bytes
    check_size(len(data), limit)
    budget = _ItemBudget(max_items)
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=limit, max_str_len=limit,
                               max_array_len=max_items, max_map_len=max_items, max_ext_len=0,
                               list_hook=budget.list_hook, object_hook=budget.object_hook)
    except _TooManyItems as exc:
        raise CodecError(ErrorCode.PAYLOAD_TOO_LARGE, f"the message holds {exc}",
                         {"limit_items": exc.limit}) from None
    except Exception as exc:  # msgpack raises several unrelated types
        if "max_ext_len" in str(exc):
            raise CodecError(ErrorCode.BAD_MESSAGE, "msgpack ext types are not allowed on the wire") from None
        if "exceeds max_" in str(exc):  # one container or string over its limit, refused at its header
            raise CodecError(ErrorCode.PAYLOAD_TOO_LARGE, f"{exc} (the channel's limits: {limit} bytes, "
                             f"{max_items} items)", {"limit_bytes": limit, "limit_items": max_items}) from None
        raise CodecError(ErrorCode.BAD_MESSAGE, f"malformed msgpack: {exc or type(exc).__name__}") from None


def _envelope_int(obj: dict[str, Any], key: str) -> int | None:
    """An integer field of the envelope (``None`` when absent); anything else is ``BAD_MESSAGE``."""
    value = obj.get(key)
    if value is None:
        return None
    if not isinstance(value, int) or isinstance(value, bool):
        raise CodecError(ErrorCode.BAD_MESSAGE, f"envelope {key} must be an integer (ns), got "
                         f"{type(value).__name__}")
    return value


def unpack_envelope(data: bytes, *, max_bytes: int | None = None,
                    max_items: int = DEFAULT_MAX_ITEMS) -> tuple[dict[str, Any], Meta]:
    """Unpack the envelope within limits (see :func:`unpack_bounded`) without validating the body;
    raises :class:`CodecError`."""
    obj = unpack_bounded(data, max_bytes=max_bytes, max_items=max_items)
    if not isinstance(obj, dict) or not isinstance(obj.get("schema"), str) or "v" not in obj:
        raise CodecError(ErrorCode.BAD_MESSAGE, "not an envelope: a map with schema, v and body is expected")
    body = obj.get("body")
    if not isinstance(body, dict):
        raise CodecError(ErrorCode.BAD_MESSAGE, "envelope body must be a map")
    for key in ("id", "src"):
        if not isinstance(obj.get(key) or "", str):
            raise CodecError(ErrorCode.BAD_MESSAGE, f"envelope {key} must be a string")
    meta = Meta(schema=obj["schema"], version=obj["v"] if isinstance(obj["v"], int) else -1,
                id=obj.get("id") or new_id(), ts_ns=_envelope_int(obj, "ts_ns") or 0,
                deadline_ns=_envelope_int(obj, "deadline_ns"), src=obj.get("src") or "")
    return body, meta


def validate_body(model: type[M], body: dict[str, Any], meta: Meta) -> M:
    """Check schema name and version, then validate ``body`` as ``model``."""
    if meta.schema != model.SCHEMA:
        raise CodecError(ErrorCode.SCHEMA_MISMATCH, f"expected {model.SCHEMA}, got {meta.schema}",
                         {"expected": model.SCHEMA, "got": meta.schema})
    if meta.version != model.VERSION:
        raise CodecError(ErrorCode.UNSUPPORTED_VERSION,
                         f"{model.SCHEMA} v{meta.version} is not supported (v{model.VERSION} is)",
                         {"supported": [model.VERSION], "got": meta.version})
    try:
        return model.model_validate(body)
    except ValidationError as exc:
        errors = [{"loc": ".".join(map(str, e["loc"])), "msg": e["msg"]} for e in exc.errors()[:10]]
        raise CodecError(ErrorCode.INVALID_ARGUMENT, f"{model.SCHEMA}: {errors[0]['loc']}: {errors[0]['msg']}",
                         {"errors": errors}) from None


def decode(data: bytes, model: type[M], *, max_bytes: int | None = None,
           max_items: int = DEFAULT_MAX_ITEMS) -> tuple[M, Meta]:
    """Unpack and validate one message; raises :class:`CodecError` with the reply code."""
    body, meta = unpack_envelope(data, max_bytes=max_bytes, max_items=max_items)
    return validate_body(model, body, meta), meta
