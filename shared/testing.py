"""The in-process bus: a :class:`shared.bus.Caller` answered by service objects of this process.

For tests, the evaluations and ``bench``: the pipeline runs on the services' own handlers without a
transport. It keeps the bus's contract: each call runs under its deadline (the channel's timeout or
``timeout_s``) and a late handler is cancelled and raises :class:`shared.bus.RpcTimeout` (a
:class:`shared.bus.RemoteTimeout`, as the real service answers); a handler's :class:`CodedError`
comes back as a :class:`shared.bus.RemoteError` with its code, a crash as ``INTERNAL``. With
``wire=True`` (the default) every request, reply and error reply also goes through the real codec
(:mod:`shared.messages`) within the channel's limits, so what the wire refuses is refused here too and
handlers see what they see behind a real bus (read-only arrays, coerced dtypes).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Mapping
from typing import Protocol

from shared.bus import (
    BadReply,
    Caller,
    NoResponder,
    RemoteError,
    RequestContext,
    RpcTimeout,
    decode_bounded,
    error_reply,
    remote_error,
)
from shared.channels import Rep, Req, RpcChannel
from shared.messages import CodecError, ErrorReply, Meta, WireModel, decode, encode, new_id


class HandlerSource(Protocol):
    """What answers a service's channels in process: a :class:`shared.service.Service` (set up)."""

    name: str

    def handlers(self) -> dict[str, Callable[..., Awaitable[WireModel]]]: ...


class InProcessBus(Caller):
    """A :class:`shared.bus.Caller` over ``services`` (by wire service name); see the module."""

    def __init__(self, services: Mapping[str, HandlerSource], *, robot: str = "r1", wire: bool = True) -> None:
        self.services = dict(services)
        self.robot = robot
        self.wire = wire
        self.src = "inproc/client"

    async def call_with_meta(self, channel: RpcChannel[Req, Rep], request: Req, *, timeout_s: float | None = None,
                             robot: str | None = None, key: str | None = None) -> tuple[Rep, Meta]:
        """The handler's reply to ``request`` and its envelope (``src`` = ``<service>/inproc``); raises the
        :class:`shared.bus.BusError` the real bus would."""
        timeout_s = channel.timeout_s if timeout_s is None else timeout_s
        key = key or channel.key(robot or self.robot)
        service = self.services.get(channel.service)
        handler = None if service is None else service.handlers().get(channel.method)
        if service is None or handler is None:
            raise NoResponder(f"{key}: no service answers this key")
        if timeout_s <= 0:
            raise RpcTimeout(f"{key}: no reply within {timeout_s:g} s")
        deadline_ns = time.time_ns() + int(timeout_s * 1e9)
        src = f"{service.name}/inproc"
        payload = encode(request, deadline_ns=deadline_ns, src=self.src) if self.wire else b""
        try:
            if self.wire:
                request, meta = await decode_bounded(payload, channel.request, max_bytes=channel.max_request_bytes,
                                                     max_items=channel.max_items)
            else:
                meta = Meta(schema=request.SCHEMA, version=request.VERSION, deadline_ns=deadline_ns, src=self.src)
            async with asyncio.timeout(timeout_s):
                reply = await handler(request, RequestContext(meta=meta, key=key))
            if not isinstance(reply, channel.reply):
                raise TypeError(f"handler returned {type(reply).__name__}, not {channel.reply.__name__}")
        except Exception as exc:
            raise self._remote_error(error_reply(exc, key)) from exc
        if not self.wire:
            return reply, Meta(schema=reply.SCHEMA, version=reply.VERSION, id=meta.id, src=src)
        data = encode(reply, id=meta.id, src=src)
        try:
            return await decode_bounded(data, channel.reply, max_bytes=channel.max_reply_bytes,
                                        max_items=channel.max_items)
        except CodecError as exc:
            raise BadReply(f"{key}: {exc.message}", details=exc.details) from None

    def _remote_error(self, err: ErrorReply) -> RemoteError:
        """The caller's error for ``err``; with ``wire``, after its round trip through the codec."""
        if self.wire:
            err, _ = decode(encode(err, id=new_id(), src="inproc"), ErrorReply)
        return remote_error(err)

