"""asyncio over zenoh-python: RPC (queryable + get with deadline), streams, liveliness.

zenoh-python is synchronous and calls handlers on its own threads. Every callback here only copies
the payload out and hands it to the event loop with ``call_soon_threadsafe``; it never blocks and
never calls zenoh. Sessions are opened in the running process (never inherited through fork) and
closed explicitly in :meth:`Bus.close`.

Two process-wide settings keep the per-message cost flat (see ``bench bus``): zenoh's own threads
keep one Python thread state for their lifetime (:func:`_keep_thread_state`), and glibc recycles
payload-sized buffers, in one arena, instead of faulting fresh pages in for every message, and
hands them back shortly after a large request (:func:`set_payload_buffers`; the onboard bridge hands
them back to the OS at once instead, so that its memory stays flat whatever it is sent).

Callers tell apart four failures: :class:`RpcTimeout` (deadline passed), :class:`NoResponder`
(nobody serves the key), :class:`RemoteError` (the service answered with a coded error) and
:class:`BadReply` (the answer did not decode).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import functools
import json
import logging
import os
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import zenoh

from shared.channels import (
    Rep,
    Req,
    RpcChannel,
    StreamChannel,
    liveliness_key,
    max_message_bytes,
    shm_warm_key,
)
from shared.errors import CodedError, DefaultCodedError, ErrorCode
from shared.messages import (
    CodecError,
    ErrorReply,
    Meta,
    WireModel,
    check_size,
    decode,
    encode,
    new_id,
    unpack_envelope,
    validate_body,
)
from shared.settings import BusSettings

log = logging.getLogger(__name__)

ENCODING = zenoh.Encoding("application/msgpack")
#: Extra seconds zenoh waits past our own deadline, so our timeout fires first and is typed.
_ZENOH_TIMEOUT_MARGIN_S = 0.5

#: Messages at least this long are decoded and validated in a worker thread, off the event loop
#: (below it, decoding takes well under a millisecond).
OFFLOAD_BYTES = 1 << 20
#: Error replies are small; a longer one is a bad reply.
_MAX_ERROR_REPLY_BYTES = 1 << 20
#: What zenoh's receive path lets through (``BusSettings.zenoh_config_json``).
_MAX_MESSAGE_BYTES = max_message_bytes()

M = TypeVar("M", bound=WireModel)


async def decode_bounded(data: bytes, model: type[M], *, max_bytes: int, max_items: int) -> tuple[M, Meta]:
    """:func:`shared.messages.decode` within a channel's limits; a large message in a worker thread."""
    check_size(len(data), max_bytes)
    if len(data) < OFFLOAD_BYTES:
        return decode(data, model, max_bytes=max_bytes, max_items=max_items)
    return await asyncio.to_thread(decode, data, model, max_bytes=max_bytes, max_items=max_items)


# --------------------------------------------------------------------------------------------------
# process-wide costs of crossing from zenoh into Python
# --------------------------------------------------------------------------------------------------

_zenoh_thread = threading.local()


def _keep_thread_state() -> None:
    """Keep the calling zenoh thread's Python thread state alive between callbacks.

    pyo3 enters Python with ``PyGILState_Ensure`` and leaves with ``PyGILState_Release``; on a thread
    Python did not create, that builds and tears down a thread state (and maps its frame stack) on
    every callback, several times the cost of the callback itself. One outstanding
    ``PyGILState_Ensure`` per thread keeps the nesting count above zero, the pinning CPython's C-API
    documentation describes for foreign threads that call in repeatedly. Called with the GIL held,
    it only increments that count. (``threading.local`` lives in the thread state, so the flag is
    seen again exactly when the state was kept.)"""
    if not getattr(_zenoh_thread, "kept", False):
        _zenoh_thread.kept = True
        ctypes.pythonapi.PyGILState_Ensure()


_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8


#: ``release``: buffers from this size up are mapped apart and unmapped when freed.
_RELEASE_MMAP_BYTES = 1 << 20


@functools.cache
def set_payload_buffers(policy: str = "recycle") -> None:
    """What glibc does with freed payload-sized buffers, process-wide (glibc only; the first call's
    ``policy``, a :class:`BusSettings` ``payload_buffers`` value, holds).

    Every message makes a few payload-sized copies (zenoh -> bytes, msgpack bin -> bytes, packer ->
    bytes, bytes -> zenoh). ``recycle``: buffers below 32 MiB come from the heap, and up to 64 MiB of
    freed heap is kept. With glibc's defaults, freeing them trims the heap back to the OS as soon as
    its free top exceeds twice the largest buffer seen, so the next message faults all those pages in
    again (about 200 page faults per 240 KB echo on the server, a third of its time); these are the
    values glibc's own sliding threshold settles on after one 32 MiB message. Every thread allocates
    from the one main arena (``M_ARENA_MAX`` 1, set before zenoh and the worker threads start, unless
    the environment sets glibc's ``MALLOC_ARENA_MAX``), so
    that the trim after a large request (:meth:`Bus._release_heap_soon`) reaches the payloads freed
    on any thread: a thread's own arena keeps up to 64 MiB of freed heap, which ``malloc_trim`` does
    not hand back (it trims only the main arena's top). After the decoding bombs the offboard
    services kept +44 to +91 MB with an arena per thread, +1 to +3 MB of their own heap with one; a
    4 MiB round trip is unchanged (``bench bus``, load 7-9: 7.2-8.0 ms against 7.0-8.3 ms).
    ``release``: buffers of 1 MiB and more are mapped apart and unmapped when freed, and freed heap
    above 2 MiB is trimmed, in every arena: memory stays flat without a trim, but every large
    message faults its pages in (``bench bus``, load 6-7.5: a 4 MiB round trip 31-57 ms against
    7-8 ms recycled, with or without zenoh's shared memory; 240 KB unchanged)."""
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is None:
        return
    mmap_bytes = 32 << 20 if policy == "recycle" else _RELEASE_MMAP_BYTES
    mallopt(_M_MMAP_THRESHOLD, mmap_bytes)
    mallopt(_M_TRIM_THRESHOLD, 2 * mmap_bytes)
    if policy == "recycle" and "MALLOC_ARENA_MAX" not in os.environ:  # glibc's own variable wins
        mallopt(_M_ARENA_MAX, 1)


#: After a request at least this large, freed heap is handed back to the OS (glibc ``malloc_trim``,
#: in a worker thread): without it the payload-sized buffers zenoh and the codec freed stay in the
#: heap (a stack's services kept +75 to +119 MB after 48 bombs of 16-33 MB). What it leaves is the
#: shared-memory pools of the senders mapped in (``BusSettings.shared_memory``): shared pages, a
#: 16 MiB pool per sender on the host, mapped by the first large message from it.
_TRIM_AFTER_BYTES = 8 << 20
#: The trim runs this long after a large request (once per interval however many arrive): zenoh
#: lets go of a request's buffers on its own threads after the reply, so a trim on the loop's next
#: turn still found them held (a bare server kept +22 MB of 16-33 MB bombs, +5 MB 50 ms later).
_TRIM_DELAY_S = 0.1


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    return getattr(ctypes.CDLL(None), "malloc_trim", None)


def _release_freed_heap() -> None:
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


#: :meth:`Bus.warm_shared_memory`: this many messages of this size must arrive in shared memory.
#: zenoh builds a sender's pool on its first large message (~1.5 ms per MiB of pool: 25-40 ms for the
#: default 16 MiB) and pays again on the second (~15 ms), whoever receives them; a receiver maps a
#: sender's pool once (~6 ms). Measured on bare zenoh-python sessions, two processes, 1.2 MB replies.
_WARM_MESSAGES = 3
_WARM_PAYLOAD_BYTES = 1 << 20
#: Sends at most this often while the helper's subscription travels to this session.
_WARM_RESEND_S = 0.02


def is_loopback(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/localhost:7447#iface=lo``,
    ``tcp/[::1]:7447``) names this host's loopback: the only peer a process knows shares its memory."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    _, _, address = locator.partition("/")
    host = address.rsplit(":", 1)[0].strip("[]").lower()
    return host == "localhost" or host == "::1" or host.startswith("127.")


# --------------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------------


class BusError(DefaultCodedError):
    """Base of every failure a caller sees; carries ``{code, message, retryable, details}``; ``str()``
    is ``"CODE: message"``."""

    __str__ = CodedError.__str__


class RpcTimeout(BusError):
    """No answer before the deadline."""

    default_code = ErrorCode.DEADLINE_EXCEEDED


class NoResponder(BusError):
    """No queryable serves the key."""

    default_code = ErrorCode.UNAVAILABLE


class RemoteError(BusError):
    """The service answered with a coded error."""


class RemoteTimeout(RemoteError, RpcTimeout):
    """The service enforced the caller's deadline and said so: a coded remote error and a timeout both
    (whichever of the two deadlines fires first on a loaded host, the caller sees an :class:`RpcTimeout`)."""


class BadReply(BusError):
    """The answer could not be decoded as the expected reply."""

    default_code = ErrorCode.BAD_MESSAGE


class ServiceError(CodedError):
    """Raised by a handler to answer with a coded error instead of a reply (any :class:`CodedError`
    does; this one is for codes that belong to no error class of the service)."""


def error_reply(exc: Exception, key: str) -> ErrorReply:
    """What the bus answers when the handler of ``key`` raised ``exc``: a :class:`CodedError` as it is,
    a timeout (the request's deadline) as ``DEADLINE_EXCEEDED``, anything else as ``INTERNAL``."""
    if isinstance(exc, CodedError):
        return ErrorReply(code=exc.code, message=exc.message, retryable=exc.retryable, details=exc.details)
    if isinstance(exc, TimeoutError):
        return ErrorReply(code=ErrorCode.DEADLINE_EXCEEDED, retryable=True,
                          message=f"{key}: handler passed the request deadline")
    log.error("handler of %s failed", key, exc_info=exc)
    return ErrorReply(code=ErrorCode.INTERNAL, message=f"{type(exc).__name__}: {exc}")


def remote_error(err: ErrorReply) -> RemoteError:
    """The caller's side of an error reply: a :class:`RemoteTimeout` for ``DEADLINE_EXCEEDED`` (the
    server enforced the caller's own deadline first), else a :class:`RemoteError` with its code."""
    cls = RemoteTimeout if err.code == ErrorCode.DEADLINE_EXCEEDED else RemoteError
    return cls(err.message, code=err.code, retryable=err.retryable, details=err.details)


# --------------------------------------------------------------------------------------------------
# handlers
# --------------------------------------------------------------------------------------------------


@dataclass
class RequestContext:
    """What a handler knows about the request besides its body."""

    meta: Meta
    key: str


#: ``handler(request, ctx) -> reply`` of one channel (async).
Handler = Callable[[Req, RequestContext], Awaitable[Rep]]


class Caller(Protocol):
    """What calls RPCs: :class:`Bus`, and :class:`shared.testing.InProcessBus` in tests and evaluations.
    Both raise a :class:`BusError` subclass for every failure, a deadline passed included."""

    robot: str

    async def call_with_meta(self, channel: RpcChannel[Req, Rep], request: Req, *, timeout_s: float | None = None,
                             robot: str | None = None, key: str | None = None) -> tuple[Rep, Meta]:
        """:meth:`call`, also returning the reply's envelope (``src`` = the answering ``service/instance``)."""
        ...

    async def call(self, channel: RpcChannel[Req, Rep], request: Req, *, timeout_s: float | None = None,
                   robot: str | None = None, key: str | None = None) -> Rep:
        """Send ``request`` and return the decoded reply; raises a :class:`BusError` subclass."""
        reply, _ = await self.call_with_meta(channel, request, timeout_s=timeout_s, robot=robot, key=key)
        return reply


@dataclass
class EndpointStats:
    """Counters of one served channel."""

    inflight: int = 0
    queued: int = 0
    served: int = 0
    errors: int = 0
    rejected: int = 0


@dataclass
class _Endpoint:
    channel: RpcChannel
    handler: Handler[Any, Any]
    key: str
    semaphore: asyncio.Semaphore
    stats: EndpointStats = field(default_factory=EndpointStats)
    queryable: Any = None
    instance_queryable: Any = None


class Subscription:
    """An async iterator over decoded stream messages, fed by a bounded queue.

    ``latest_only`` channels drop the oldest message when the queue is full and decode a large one
    only when it is taken, in the taker's task (a camera frame's arrays decode zero-copy in about
    0.2 ms, less than a worker thread's hop costs its latency; a frame a newer one replaced is
    never decoded); the others drop the newest and count it in ``dropped`` (never blocking zenoh's
    thread)."""

    def __init__(self, channel: StreamChannel, queue_size: int) -> None:
        self.channel = channel
        #: Decoded messages; on a latest-only channel also a large one's bytes, decoded when taken.
        self.queue: asyncio.Queue[tuple[WireModel, Meta] | bytes] = asyncio.Queue(maxsize=queue_size)
        self.dropped = 0
        self.invalid = 0
        self.subscriber: Any = None
        #: Large messages waiting for the decoding worker, in arrival order (bounded like the queue).
        self._undecoded: deque[bytes] = deque()
        self._worker: asyncio.Task[None] | None = None

    def _on_sample(self, sample: zenoh.Sample) -> Any:
        """On zenoh's thread: the payload's bytes, or ``None`` for one over the channel's limit (never
        raises into zenoh)."""
        try:
            if len(sample.payload) > self.channel.max_bytes:
                self.invalid += 1
                return None
            return sample.payload.to_bytes()
        except Exception:  # defensive: a callback must not raise into zenoh
            self.invalid += 1
            return None

    def _offer(self, payload: bytes) -> None:
        """On the loop: decode a small message now; a large one (or any behind one) in the worker,
        or on a latest-only channel when it is taken."""
        if self.channel.latest_only and len(payload) >= OFFLOAD_BYTES:
            self._put(payload)
            return
        if len(payload) < OFFLOAD_BYTES and self._worker is None:
            self._put(self._decode(payload))
            return
        if len(self._undecoded) >= self.queue.maxsize:  # never latest-only: those returned above
            self.dropped += 1
            return
        self._undecoded.append(payload)
        if self._worker is None:
            self._worker = asyncio.get_running_loop().create_task(self._decode_undecoded())

    async def _decode_undecoded(self) -> None:
        try:
            while self._undecoded:
                self._put(await asyncio.to_thread(self._decode, self._undecoded.popleft()))
        finally:
            self._worker = None

    def _decode(self, payload: bytes) -> tuple[WireModel, Meta] | CodecError:
        try:
            return decode(payload, self.channel.model, max_bytes=self.channel.max_bytes,
                          max_items=self.channel.max_items)
        except CodecError as exc:
            return exc

    def _put(self, item: tuple[WireModel, Meta] | bytes | CodecError) -> None:
        if isinstance(item, CodecError):
            self.invalid += 1
            log.warning("dropped an invalid message on %s: %s", self.channel.topic, item)
            return
        if self.queue.full():
            self.dropped += 1
            if not self.channel.latest_only:
                return
            self.queue.get_nowait()
        self.queue.put_nowait(item)

    def __aiter__(self) -> AsyncIterator[tuple[WireModel, Meta]]:
        return self

    async def __anext__(self) -> tuple[WireModel, Meta]:
        while True:
            item = await self.queue.get()
            if not isinstance(item, bytes):
                return item
            decoded = self._decode(item)
            if not isinstance(decoded, CodecError):
                return decoded
            self._put(decoded)  # counted and logged; wait for the next


# --------------------------------------------------------------------------------------------------
# the bus
# --------------------------------------------------------------------------------------------------


class Bus(Caller):
    """One zenoh session seen from asyncio. Use ``async with Bus.open(settings) as bus``."""

    def __init__(self, session: zenoh.Session, settings: BusSettings, name: str) -> None:
        self.session = session
        self.settings = settings
        self.robot = settings.robot
        self.name = name
        self.src = f"{name}/{settings.instance}"
        self.loop = asyncio.get_running_loop()
        self.endpoints: dict[str, _Endpoint] = {}
        self._subscriptions: list[Subscription] = []
        self._publishers: dict[str, Any] = {}
        self._tokens: list[Any] = []
        self._watchers: list[Any] = []
        self._tasks: set[asyncio.Task[Any]] = set()
        self._closed = False
        self._instances: dict[str, dict[str, int]] = {}
        self._round_robin = 0
        self._trim_timer: asyncio.TimerHandle | None = None

    # ---- lifecycle ----------------------------------------------------------------------------------

    @classmethod
    async def open(cls, settings: BusSettings, name: str = "client") -> Bus:
        """Open a session (in a worker thread: ``zenoh.open`` blocks while it connects)."""
        set_payload_buffers(settings.payload_buffers)
        conf = settings.to_zenoh()
        session = await asyncio.to_thread(zenoh.open, conf)
        return cls(session, settings, name)

    async def __aenter__(self) -> Bus:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Undeclare everything, let in-flight handlers finish briefly, close the session."""
        if self._closed:
            return
        self._closed = True
        if self._trim_timer is not None:
            self._trim_timer.cancel()
        for ep in self.endpoints.values():
            for queryable in (ep.queryable, ep.instance_queryable):
                with contextlib.suppress(Exception):
                    queryable.undeclare()
        if self._tasks:
            _, pending = await asyncio.wait(set(self._tasks), timeout=2.0)
            for task in pending:
                task.cancel()
        for sub in self._subscriptions:
            if sub._worker is not None:
                sub._worker.cancel()
        for entity in [*self._watchers, *(s.subscriber for s in self._subscriptions),
                       *self._publishers.values(), *self._tokens]:
            with contextlib.suppress(Exception):
                entity.undeclare()
        await asyncio.to_thread(self.session.close)

    def _release_heap_soon(self) -> None:
        """Hand freed heap back to the OS :data:`_TRIM_DELAY_S` after a large request."""
        if self._trim_timer is None:
            self._trim_timer = self.loop.call_later(_TRIM_DELAY_S, self._release_heap)

    def _release_heap(self) -> None:
        self._trim_timer = None
        self.loop.run_in_executor(None, _release_freed_heap)

    def _post(self, fn: Callable[..., Any], *args: Any) -> None:
        """Hand work to the event loop from a zenoh thread; a closed loop just drops it."""
        _keep_thread_state()
        with contextlib.suppress(RuntimeError):
            self.loop.call_soon_threadsafe(fn, *args)

    # ---- RPC client ---------------------------------------------------------------------------------

    async def call_with_meta(self, channel: RpcChannel[Req, Rep], request: Req, *, timeout_s: float | None = None,
                             robot: str | None = None, key: str | None = None) -> tuple[Rep, Meta]:
        """:meth:`Caller.call`, also returning the reply's envelope (``src`` = the answering ``service/instance``).

        With several live instances of the service (liveliness), each call goes to the one with the
        fewest calls in flight from this bus, on its instance key; zenoh alone would send every
        query to the same replica. A reply must carry the request's id (``meta.id``): one that
        answers another request is a :class:`BadReply`.
        """
        timeout_s = channel.timeout_s if timeout_s is None else timeout_s
        base = channel.key(robot or self.robot)
        instance = self._pick_instance(channel.service) if key is None and robot in (None, self.robot) else None
        deadline_ns = time.time_ns() + int(timeout_s * 1e9)
        request_id = new_id()
        payload = encode(request, id=request_id, deadline_ns=deadline_ns, src=self.src)
        if instance is None:
            data = await self.request_raw(key or base, payload, timeout_s, priority=channel.priority)
        else:
            load = self._instances[channel.service]
            load[instance] = load.get(instance, 0) + 1
            try:
                data = await self.request_raw(f"{base}/{instance}", payload, timeout_s, priority=channel.priority)
            except NoResponder:  # the instance left between liveliness and the call
                data = await self.request_raw(base, payload, max(0.05, (deadline_ns - time.time_ns()) / 1e9),
                                              priority=channel.priority)
            finally:
                if instance in load:
                    load[instance] -= 1
        try:
            reply, meta = await decode_bounded(data, channel.reply, max_bytes=channel.max_reply_bytes,
                                               max_items=channel.max_items)
        except CodecError as exc:
            raise BadReply(f"{key or base}: {exc.message}", details=exc.details) from None
        if meta.id != request_id:
            raise BadReply(f"{key or base}: the reply answers request {meta.id[:32]!r}, not this one")
        return reply, meta

    def _pick_instance(self, service: str) -> str | None:
        """The least-loaded live instance of ``service`` when there are several, else ``None``."""
        load = self._instances.get(service)
        if load is None:
            load = self._instances[service] = {}

            def on_change(alive: bool, svc: str, instance: str) -> None:
                if alive:
                    load.setdefault(instance, 0)
                else:
                    load.pop(instance, None)

            self.watch_alive(on_change, service=service)
            return None
        if len(load) < 2:
            return None
        self._round_robin += 1
        names = sorted(load)
        start = self._round_robin % len(names)
        rotated = names[start:] + names[:start]
        return min(rotated, key=lambda n: load[n])

    async def request_raw(self, key: str, payload: bytes, timeout_s: float, *, priority: str = "DATA") -> bytes:
        """Send raw bytes to ``key`` (at a ``zenoh.Priority`` name); return the first ok reply's bytes or
        raise a typed error. A payload longer than any channel allows is refused here
        (``PAYLOAD_TOO_LARGE``): the receiving transport would drop it, and the caller would only time out."""
        if len(payload) > _MAX_MESSAGE_BYTES:
            raise BusError(f"{key}: {len(payload)} bytes, longer than any message the bus carries "
                           f"({_MAX_MESSAGE_BYTES} bytes)", code=ErrorCode.PAYLOAD_TOO_LARGE, retryable=False)
        fut: asyncio.Future[tuple[str, bytes, str]] = self.loop.create_future()

        def settle(item: tuple[str, bytes, str]) -> None:
            if not fut.done():
                fut.set_result(item)

        first: list[tuple[str, bytes, str]] = []

        def on_reply(reply: zenoh.Reply) -> None:
            if first:
                return
            try:
                if reply.ok is not None:
                    first.append(("ok", reply.ok.payload.to_bytes(), ""))
                else:
                    first.append(("err", reply.err.payload.to_bytes(), str(reply.err.encoding)))
            except Exception as exc:  # defensive: never raise into zenoh's thread
                first.append(("bad", repr(exc).encode(), ""))

        def on_done() -> None:
            self._post(settle, first[0] if first else ("done", b"", ""))

        # indirect=False: no Python relay thread per call (it doubled the round trip); the callbacks
        # only copy bytes out and post to the loop. With the default consolidation zenoh delivers the
        # reply together with the end of the query, so posting once from on_done costs no latency
        # and wakes the loop once, after zenoh's thread is done with the GIL.
        self.session.get(key, zenoh.handlers.Callback(on_reply, on_done, indirect=False), payload=payload,
                         encoding=ENCODING, target=zenoh.QueryTarget.BEST_MATCHING,
                         timeout=timeout_s + _ZENOH_TIMEOUT_MARGIN_S, priority=getattr(zenoh.Priority, priority))
        timer = self.loop.call_later(timeout_s, settle, ("timeout", b"", ""))
        try:
            kind, data, encoding = await fut
        finally:
            timer.cancel()
        if kind == "ok":
            return data
        if kind == "timeout":
            raise RpcTimeout(f"{key}: no reply within {timeout_s:g} s")
        if kind == "done":
            raise NoResponder(f"{key}: no service answers this key")
        if kind == "bad":
            raise BadReply(f"{key}: {data.decode(errors='replace')}")
        raise self._remote_error(key, data, encoding)

    @staticmethod
    def _remote_error(key: str, data: bytes, encoding: str) -> BusError:
        if encoding.startswith("zenoh/string"):  # produced by zenoh itself, e.g. "Timeout"
            text = data.decode(errors="replace")
            if text.strip().lower() == "timeout":
                return RpcTimeout(f"{key}: zenoh query timeout")
            return RemoteError(f"{key}: {text}", code=ErrorCode.UNAVAILABLE)
        try:
            body, meta = unpack_envelope(data, max_bytes=_MAX_ERROR_REPLY_BYTES)
            err = validate_body(ErrorReply, body, meta)
        except CodecError as exc:
            return BadReply(f"{key}: undecodable error reply: {exc.message}")
        return remote_error(err)

    # ---- RPC server ---------------------------------------------------------------------------------

    def serve(self, channel: RpcChannel[Req, Rep], handler: Handler[Req, Rep], *,
              robot: str | None = None) -> EndpointStats:
        """Answer ``channel`` with ``handler(request, ctx) -> reply`` (async). Returns live counters."""
        key = channel.key(robot or self.robot)
        ep = _Endpoint(channel, handler, key, asyncio.Semaphore(channel.max_concurrency))

        def queryable(reply_key: str) -> Any:
            def on_query(query: zenoh.Query) -> None:
                self._post(self._accept, ep, query, reply_key)

            # indirect=False: the callback only posts to the loop, so it may run on zenoh's own
            # thread; a Python relay thread would add one more hop to every request.
            return self.session.declare_queryable(reply_key, zenoh.handlers.Callback(on_query, indirect=False),
                                                  complete=True)

        ep.queryable = queryable(key)
        # the instance key lets a caller pick this replica (see :meth:`call`)
        ep.instance_queryable = queryable(f"{key}/{self.settings.instance}")
        self.endpoints[key] = ep
        return ep.stats

    def _accept(self, ep: _Endpoint, query: zenoh.Query, reply_key: str) -> None:
        stats = ep.stats
        refusal = None
        if self._closed:
            refusal = ErrorReply(code=ErrorCode.UNAVAILABLE, retryable=True, message=f"{self.src} is shutting down")
        elif stats.inflight + stats.queued >= ep.channel.max_pending:
            stats.rejected += 1
            pending = stats.inflight + stats.queued
            refusal = ErrorReply(code=ErrorCode.RESOURCE_EXHAUSTED, retryable=True, details={"pending": pending},
                                 message=f"{ep.key}: {pending} requests pending, limit {ep.channel.max_pending}")
        if refusal is not None:
            self._reply_error(query, ep, refusal)
            with contextlib.suppress(Exception):
                query.drop()
            return
        stats.queued += 1
        self._tasks.add(self.loop.create_task(self._handle(ep, query, reply_key)))

    async def _handle(self, ep: _Endpoint, query: zenoh.Query, reply_key: str) -> None:
        """Decode, run the handler under the request's deadline, reply on ``reply_key`` (the key of the
        queryable that got the query: the base key or this instance's)."""
        stats = ep.stats
        started = False
        size = 0
        try:
            zbytes = query.payload
            ch = ep.channel
            size = 0 if zbytes is None else len(zbytes)
            check_size(size, ch.max_request_bytes)  # before copying it out
            if zbytes is None:
                payload = b""
            else:  # a large payload is copied out off the loop too
                payload = zbytes.to_bytes() if size < OFFLOAD_BYTES else await asyncio.to_thread(zbytes.to_bytes)
            request, meta = await decode_bounded(payload, ch.request, max_bytes=ch.max_request_bytes,
                                                 max_items=ch.max_items)
            remaining = meta.remaining_s()
            if remaining is not None and remaining <= 0:
                raise ServiceError(ErrorCode.DEADLINE_EXCEEDED, "request arrived past its deadline")
            async with ep.semaphore:
                stats.queued -= 1
                stats.inflight += 1
                started = True
                remaining = meta.remaining_s()
                async with asyncio.timeout(remaining if remaining is not None else ep.channel.timeout_s):
                    reply = await ep.handler(request, RequestContext(meta=meta, key=ep.key))
            if not isinstance(reply, ep.channel.reply):
                raise TypeError(f"handler returned {type(reply).__name__}, not {ep.channel.reply.__name__}")
            query.reply(reply_key, encode(reply, id=meta.id, src=self.src), encoding=ENCODING)
            stats.served += 1
        except asyncio.CancelledError:
            self._reply_error(query, ep, ErrorReply(code=ErrorCode.UNAVAILABLE, retryable=True,
                                                    message=f"{self.src} stopped while handling the request"))
            raise
        except Exception as exc:
            self._reply_error(query, ep, error_reply(exc, ep.key))
        finally:
            if started:
                stats.inflight -= 1
            else:
                stats.queued -= 1
            with contextlib.suppress(Exception):
                query.drop()
            # here rather than as a done callback, which would cost the loop one more turn per request
            self._tasks.discard(asyncio.current_task())  # type: ignore[arg-type]
            if size >= _TRIM_AFTER_BYTES:
                self._release_heap_soon()

    def _reply_error(self, query: zenoh.Query, ep: _Endpoint, err: ErrorReply) -> None:
        ep.stats.errors += 1
        with contextlib.suppress(Exception):
            query.reply_err(encode(err, src=self.src), encoding=ENCODING)

    # ---- streams ------------------------------------------------------------------------------------

    async def publish(self, channel: StreamChannel[M], msg: M, *, robot: str | None = None) -> None:
        """Publish on a stream; reliable streams block in a worker thread, latest-only ones drop."""
        key = channel.key(robot or self.robot)
        pub = self._publishers.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.DROP if channel.latest_only else zenoh.CongestionControl.BLOCK
            pub = self.session.declare_publisher(key, encoding=ENCODING, congestion_control=cc)
            self._publishers[key] = pub
        data = encode(msg, src=self.src)
        if channel.latest_only:
            pub.put(data)
        else:
            await asyncio.to_thread(pub.put, data)

    def subscribe(self, channel: StreamChannel, *, robot: str | None = None,
                  queue_size: int | None = None) -> Subscription:
        """Subscribe to a stream; iterate the result for ``(message, meta)``."""
        sub = Subscription(channel, queue_size or (1 if channel.latest_only else channel.queue_size))

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sub._on_sample(sample)
            if payload is not None:
                self._post(sub._offer, payload)

        sub.subscriber = self.session.declare_subscriber(channel.key(robot or self.robot),
                                                         zenoh.handlers.Callback(on_sample))
        self._subscriptions.append(sub)
        return sub

    # ---- shared memory --------------------------------------------------------------------------------

    def _loopback_endpoint(self) -> str | None:
        """The first loopback endpoint this session dials, when zenoh's shared memory is on."""
        conf = self.settings.to_zenoh()
        if json.loads(conf.get_json("transport/shared_memory/enabled") or "true") is not True:
            return None
        endpoints = json.loads(conf.get_json("connect/endpoints") or "[]")
        if isinstance(endpoints, dict):  # per-mode endpoints
            endpoints = endpoints.get(self.settings.effective_mode(), [])
        return next((e for e in endpoints if isinstance(e, str) and is_loopback(e)), None)

    async def warm_shared_memory(self, timeout_s: float = 2.0) -> float | None:
        """Pay zenoh's one-time shared-memory costs of this sender now instead of on the first large
        request it answers: a helper session of this process dials the same loopback endpoint (the
        local router) and takes :data:`_WARM_MESSAGES` messages of 1 MiB from this session there.

        Returns the seconds it took once they arrived in shared memory, or ``None`` (nothing done:
        shared memory off, no loopback endpoint, or not in ``timeout_s``: a policy that refuses the
        key, a router without shared memory). Bounded: at most ``timeout_s / _WARM_RESEND_S`` sends."""
        endpoint = self._loopback_endpoint()
        if endpoint is None:
            return None
        t0 = time.monotonic()
        key = shm_warm_key(self.robot, self.settings.instance)
        arrived = threading.Event()
        in_shm = [0]

        def on_sample(sample: zenoh.Sample) -> None:
            in_shm[0] += sample.payload.as_shm() is not None
            if in_shm[0] >= _WARM_MESSAGES:
                arrived.set()

        helper_settings = self.settings.model_copy(update={"mode": "client", "connect": [endpoint], "listen": [],
                                                           "connect_timeout_s": timeout_s})
        try:
            helper = await asyncio.to_thread(zenoh.open, helper_settings.to_zenoh())
        except Exception as exc:  # zenoh's own error types: the link or its credentials refused
            log.info("%s: shared memory not warmed, no helper session on %s: %s", self.src, endpoint, exc)
            return None
        try:
            subscriber = helper.declare_subscriber(key, zenoh.handlers.Callback(on_sample))
            payload = bytes(_WARM_PAYLOAD_BYTES)
            while not arrived.is_set() and time.monotonic() - t0 < timeout_s:
                self.session.put(key, payload)  # dropped until the subscription has reached this session
                await asyncio.to_thread(arrived.wait, _WARM_RESEND_S)
            subscriber.undeclare()
        finally:
            await asyncio.to_thread(helper.close)
        elapsed_s = time.monotonic() - t0
        if not arrived.is_set():
            log.info("%s: shared memory not warmed through %s in %.1f s", self.src, endpoint, elapsed_s)
            return None
        log.debug("%s: shared memory warmed through %s in %.0f ms", self.src, endpoint, elapsed_s * 1000)
        return elapsed_s

    # ---- liveliness ---------------------------------------------------------------------------------

    def declare_alive(self, service: str, instance: str | None = None) -> str:
        """Declare this process's liveliness token; it vanishes when the process or link dies."""
        key = liveliness_key(self.robot, service, instance or self.settings.instance)
        self._tokens.append(self.session.liveliness().declare_token(key))
        return key

    async def alive(self, service: str = "*", *, timeout_s: float = 1.0,
                    robot: str | None = None) -> list[tuple[str, str]]:
        """``[(service, instance), ...]`` with a liveliness token now."""
        key = liveliness_key(robot or self.robot, service)

        def collect() -> list[str]:
            replies = self.session.liveliness().get(key, timeout=timeout_s)
            return [str(r.ok.key_expr) for r in replies if r.ok is not None]

        keys = await asyncio.to_thread(collect)
        return sorted({tuple(k.split("/")[-2:]) for k in keys})  # type: ignore[misc]

    def watch_alive(self, on_change: Callable[[bool, str, str], None], *, service: str = "*",
                    robot: str | None = None) -> None:
        """Call ``on_change(alive, service, instance)`` on the loop for every token change
        (existing tokens are reported first)."""

        def on_sample(sample: zenoh.Sample) -> None:
            parts = str(sample.key_expr).split("/")
            if len(parts) >= 2:  # a callback never raises into zenoh
                self._post(on_change, sample.kind == zenoh.SampleKind.PUT, parts[-2], parts[-1])

        key = liveliness_key(robot or self.robot, service)
        self._watchers.append(self.session.liveliness().declare_subscriber(
            key, zenoh.handlers.Callback(on_sample), history=True))
