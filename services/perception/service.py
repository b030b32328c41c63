"""The perception service process: decodes requests, runs :func:`segment_frame`, encodes replies."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time

import numpy as np

from services.perception.errors import PerceptionError
from services.perception.hands import HandFollower, create_hand_detector
from services.perception.pipeline import segment_frame
from services.perception.segmenters import SEGMENTERS, Segmenter, create
from services.perception.settings import PerceptionSettings
from shared.bus import RequestContext, Subscription
from shared.channels import HAND, stream
from shared.errors import ErrorCode
from shared.service import Service, handles
from shared.settings import BusSettings
from shared.wire.common import Frame
from shared.wire.perception import SegmentReply, SegmentRequest

log = logging.getLogger(__name__)


def warm_up_frame(width: int = 640, height: int = 480) -> Frame:
    """A camera 0.8 m above a grey table looking straight down at a red 10 cm box, 10 cm tall."""
    f = 600.0
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(width) - width / 2, np.arange(height) - height / 2)
    box = (np.abs(u) * 0.7 / f < 0.05) & (np.abs(v) * 0.7 / f < 0.05)
    depth = np.where(box, 0.7, 0.8).astype(np.float32)
    rgb = np.where(box[..., None], np.array([200, 30, 30], np.uint8), np.array([128, 128, 128], np.uint8))
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 0.8
    return Frame(rgb=rgb.astype(np.uint8), depth=depth, K=K, T_world_camera=T)


def _warm_up(segmenter: Segmenter, settings: PerceptionSettings) -> None:
    frame = warm_up_frame()
    try:
        segment_frame(frame, SegmentRequest(frame=frame, object_name="box"), segmenter, settings)
    except PerceptionError as exc:  # the imports and most steps ran; the service still serves
        log.info("warm-up frame not segmented (%s); continuing", exc.code)
    except Exception:  # a warm-up must never keep the service from serving
        log.warning("warm-up failed; the first request will be slower", exc_info=True)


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
        self._hands: HandFollower | None = None

    async def setup(self) -> None:
        """Build the default segmenter (a misconfigured one stops the service here) and follow the
        frame stream (with a hand detector, if one is set, on its frames)."""
        await self._segmenter(self.settings.segmenter)
        assert self.bus is not None
        if self.settings.hand_detector:
            detector = await asyncio.to_thread(create_hand_detector, self.settings.hand_detector,
                                               mirrored=self.settings.hand_image_mirrored)
            self._hands = HandFollower(detector, lambda msg: self.bus.publish(HAND, msg))
        frames = self.bus.subscribe(stream(self.name, "frames"))
        self._frames_task = asyncio.create_task(self._follow(frames))

    async def warm_up(self) -> None:
        """Segment one synthetic frame with the default segmenter, so that the first request finds
        open3d loaded, every step's code run once and its memory in the heap."""
        await asyncio.to_thread(_warm_up, await self._segmenter(self.settings.segmenter), self.settings)

    async def teardown(self) -> None:
        if self._hands is not None:
            await self._hands.stop()
        if self._frames_task is not None:
            self._frames_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._frames_task

    def health_details(self) -> dict[str, str]:
        details = {"segmenter": self.settings.segmenter, "segmenters": ",".join(SEGMENTERS.names()),
                   "loaded": ",".join(sorted(self._segmenters)), "frames_received": str(self._frames_received)}
        if self._hands is not None:
            details["hands_published"] = str(self._hands.hands_published)
        if self._latest is not None:
            details["latest_frame_age_s"] = f"{time.monotonic() - self._latest[1]:.2f}"
        return details

    async def _follow(self, frames: Subscription) -> None:
        async for frame, _meta in frames:
            self._latest = (frame, time.monotonic())  # type: ignore[assignment]
            self._frames_received += 1
            if self._hands is not None:
                self._hands.offer(frame)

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
            raise PerceptionError(ErrorCode.NO_FRAME,
                                  "no frame in the request and none received on the frames stream")
        frame, received = self._latest
        age_s = time.monotonic() - received
        if age_s > self.settings.max_frame_age_s:
            raise PerceptionError(ErrorCode.STALE_FRAME,
                                  f"the latest streamed frame is {age_s:.1f} s old "
                                  f"(limit {self.settings.max_frame_age_s:g} s)", age_s=age_s)
        return frame, "stream"

    @handles("segment")
    async def segment(self, request: SegmentRequest, ctx: RequestContext) -> SegmentReply:
        frame, source = self._frame_for(request)
        segmenter = await self._segmenter(request.segmenter or self.settings.segmenter)
        return await asyncio.to_thread(segment_frame, frame, request, segmenter, self.settings, frame_source=source)
