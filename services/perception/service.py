"""The perception service process: decodes requests, runs :func:`segment_frame`, encodes replies."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

from services.perception.errors import PerceptionError
from services.perception.pipeline import segment_frame
from services.perception.segmenters import Segmenter, create, names
from services.perception.settings import PerceptionSettings
from shared.bus import RequestContext, ServiceError, Subscription
from shared.channels import stream
from shared.service import Service, handles
from shared.settings import BusSettings
from shared.wire.common import Frame
from shared.wire.perception import PerceptionErrorCode, SegmentReply, SegmentRequest

log = logging.getLogger(__name__)


class PerceptionService(Service):
    """Perception: RGB-D frame -> the object's partial cloud, normals, principal axis, coarse regions."""

    name = "perception"
    settings_model = PerceptionSettings
    settings: PerceptionSettings

    def __init__(self, bus_settings: BusSettings | None = None, settings: PerceptionSettings | None = None) -> None:
        super().__init__(bus_settings, settings)
        self._segmenters: dict[str, Segmenter] = {}
        self._segmenter_lock = asyncio.Lock()
        self._latest: tuple[Frame, float] | None = None
        self._frames_received = 0
        self._frames_task: asyncio.Task[None] | None = None

    async def setup(self) -> None:
        """Build the default segmenter (a misconfigured one stops the service here) and follow the
        frame stream."""
        await self._segmenter(self.settings.segmenter)
        assert self.bus is not None
        frames = self.bus.subscribe(stream(self.name, "frames"))
        self._frames_task = asyncio.create_task(self._follow(frames))

    async def teardown(self) -> None:
        if self._frames_task is not None:
            self._frames_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._frames_task

    def health_details(self) -> dict[str, str]:
        details = {"segmenter": self.settings.segmenter, "segmenters": ",".join(names()),
                   "loaded": ",".join(sorted(self._segmenters)), "frames_received": str(self._frames_received)}
        if self._latest is not None:
            details["latest_frame_age_s"] = f"{time.monotonic() - self._latest[1]:.2f}"
        return details

    async def _follow(self, frames: Subscription) -> None:
        async for frame, _meta in frames:
            self._latest = (frame, time.monotonic())  # type: ignore[assignment]
            self._frames_received += 1

    async def _segmenter(self, name: str) -> Segmenter:
        async with self._segmenter_lock:
            if name not in self._segmenters:
                self._segmenters[name] = await asyncio.to_thread(create, name, self.settings)
                log.info("segmenter %s ready", name)
            return self._segmenters[name]

    def _frame_for(self, request: SegmentRequest) -> tuple[Frame, str]:
        if request.frame is not None:
            return request.frame, "request"
        if self._latest is None:
            raise PerceptionError(PerceptionErrorCode.NO_FRAME,
                                  "no frame in the request and none received on the frames stream")
        frame, received = self._latest
        age_s = time.monotonic() - received
        if age_s > self.settings.max_frame_age_s:
            raise PerceptionError(PerceptionErrorCode.STALE_FRAME,
                                  f"the latest streamed frame is {age_s:.1f} s old "
                                  f"(limit {self.settings.max_frame_age_s:g} s)", age_s=age_s)
        return frame, "stream"

    @handles("segment")
    async def segment(self, request: SegmentRequest, ctx: RequestContext) -> SegmentReply:
        try:
            frame, source = self._frame_for(request)
            segmenter = await self._segmenter(request.segmenter or self.settings.segmenter)
            return await asyncio.to_thread(segment_frame, frame, request, segmenter, self.settings,
                                           frame_source=source)
        except PerceptionError as exc:
            raise ServiceError(exc.code, exc.message, retryable=exc.retryable, details=exc.details) from None
