"""The perception service over a real zenoh router: coded errors for bad frames, the frame stream."""

from __future__ import annotations

import asyncio
import importlib.util

import numpy as np
import pytest

from services.perception.service import PerceptionService
from services.perception.settings import PerceptionSettings
from shared.bus import Bus, RemoteError
from shared.channels import health, rpc, stream
from shared.errors import ErrorCode
from shared.wire.common import Frame, HealthRequest
from shared.wire.perception import SegmentReply, SegmentRequest
from tests.helpers import client_settings, peer_settings, running, spawn, stop_process, wait_healthy
from tests.perception import scenes

SEGMENT = rpc("perception", "segment")
FRAMES = stream("perception", "frames")
TIMEOUT_S = 30.0


@pytest.fixture(scope="module")
def mug_frame() -> Frame:
    return scenes.frame(scenes.scene(("mug",), 0))


def _bad_frames(good: Frame) -> dict[str, tuple[Frame, str]]:
    h, w = good.depth.shape
    return {
        "all zero depth": (good.model_copy(update={"depth": np.zeros((h, w), np.float32)}),
                           ErrorCode.NO_VALID_DEPTH),
        "all NaN depth": (good.model_copy(update={"depth": np.full((h, w), np.nan, np.float32)}),
                          ErrorCode.NO_VALID_DEPTH),
        "rgb smaller than depth": (good.model_copy(update={"rgb": good.rgb[: h // 2, : w // 2].copy()}),
                                   ErrorCode.INVALID_FRAME),
        "mask of another size": (good.model_copy(update={"mask": np.ones((h, w + 1), bool)}),
                                 ErrorCode.INVALID_FRAME),
        "pose not rigid": (good.model_copy(update={"T_world_camera": np.diag([2.0, 1, 1, 1])}),
                           ErrorCode.INVALID_FRAME),
        "empty table": (scenes.frame(scenes.empty_table()), ErrorCode.NO_OBJECT),
        "object too small": (scenes.frame(scenes.tiny_cube(0.01)), ErrorCode.CLOUD_TOO_SMALL),
        "looking at a wall only": (good.model_copy(update={"depth": _wall_depth(good)}),
                                   ErrorCode.NO_SUPPORT_PLANE),
    }


def _wall_depth(frame: Frame) -> np.ndarray:
    """Depth of a vertical wall 1 m ahead of the camera: a plane, but not one that can hold objects."""
    h, w = frame.depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    K = frame.K
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    R = frame.T_world_camera[:3, :3]
    horizontal = R.T @ np.array([frame.T_world_camera[0, 2], frame.T_world_camera[1, 2], 0.0])
    horizontal /= np.linalg.norm(horizontal)
    depth = 1.0 / (rays @ horizontal)  # the plane horizontal . p = 1 m
    return np.where(depth > 0, depth, 0).astype(np.float32)


async def _call(bus: Bus, request: SegmentRequest) -> SegmentReply:
    return await bus.call(SEGMENT, request, timeout_s=TIMEOUT_S)


async def test_bad_frames_get_coded_errors_and_the_service_keeps_serving(router_endpoint, mug_frame):
    async with (running(PerceptionService, peer_settings(router_endpoint), PerceptionSettings()),
                await Bus.open(client_settings(router_endpoint), "test") as bus):
        await wait_healthy(bus, "perception")
        for what, (frame, code) in _bad_frames(mug_frame).items():
            with pytest.raises(RemoteError) as err:
                await _call(bus, SegmentRequest(frame=frame, object_name="mug"))
            assert err.value.code == code, (what, err.value)
            assert not err.value.retryable
        reply = await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", n_regions=4))
        assert reply.frame_source == "request" and sum(not r.side for r in reply.regions) == 4
        assert 0.08 < reply.length_m < 0.2
        status = await bus.call(health("perception"), HealthRequest())
        assert status.status == "ok" and status.errors >= 8 and status.served >= 1


async def test_segmenter_choice_errors(router_endpoint, mug_frame):
    async with (running(PerceptionService, peer_settings(router_endpoint), PerceptionSettings()),
                await Bus.open(client_settings(router_endpoint), "test") as bus):
        await wait_healthy(bus, "perception")
        with pytest.raises(RemoteError) as err:
            await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", segmenter="magic"))
        assert err.value.code == ErrorCode.UNKNOWN_SEGMENTER
        assert err.value.details["known"] == ["depth", "langsam", "mask"]
        with pytest.raises(RemoteError) as err:
            await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", segmenter="mask"))
        assert err.value.code == ErrorCode.MASK_MISSING
        if importlib.util.find_spec("lang_sam") is None:
            with pytest.raises(RemoteError) as err:
                await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", segmenter="langsam"))
            assert err.value.code == ErrorCode.SEGMENTER_UNAVAILABLE
            assert "lang_sam" in err.value.message
        reply = await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", segmenter="depth"))
        assert reply.segmenter == "depth"


async def test_latest_streamed_frame_is_used_without_a_frame(router_endpoint, mug_frame):
    settings = PerceptionSettings(max_frame_age_s=60.0)
    async with (running(PerceptionService, peer_settings(router_endpoint), settings),
                await Bus.open(client_settings(router_endpoint), "camera") as bus):
        await wait_healthy(bus, "perception")
        with pytest.raises(RemoteError) as err:
            await _call(bus, SegmentRequest(object_name="mug"))
        assert err.value.code == ErrorCode.NO_FRAME and err.value.retryable
        stamped = mug_frame.model_copy(update={"stamp_ns": 42})
        reply = None
        for _ in range(50):  # the subscription may take a moment to reach the publisher
            await bus.publish(FRAMES, stamped)
            try:
                reply = await _call(bus, SegmentRequest(object_name="mug"))
                break
            except RemoteError as exc:
                assert exc.code == ErrorCode.NO_FRAME
                await asyncio.sleep(0.1)
        assert reply is not None, "the streamed frame never arrived"
        assert (reply.frame_source, reply.frame_stamp_ns) == ("stream", 42)
        status = await bus.call(health("perception"), HealthRequest())
        assert int(status.details["frames_received"]) >= 1


async def test_stale_streamed_frame_is_refused(router_endpoint, mug_frame):
    settings = PerceptionSettings(max_frame_age_s=0.2)
    async with (running(PerceptionService, peer_settings(router_endpoint), settings) as svc,
                await Bus.open(client_settings(router_endpoint), "camera") as bus):
        await wait_healthy(bus, "perception")
        for _ in range(50):
            await bus.publish(FRAMES, mug_frame)
            await asyncio.sleep(0.1)
            if svc.health_details()["frames_received"] != "0":
                break
        await asyncio.sleep(0.3)
        with pytest.raises(RemoteError) as err:
            await _call(bus, SegmentRequest(object_name="mug"))
        assert err.value.code == ErrorCode.STALE_FRAME and err.value.retryable


async def test_runs_as_its_own_process_with_env_settings(router_endpoint, mug_frame):
    """``python -m services.perception`` reads ``AFT_PERCEPTION_*``: here the default segmenter."""
    proc = spawn("services.perception", peer_settings(router_endpoint, instance="p9"),
                 env={"AFT_PERCEPTION_SEGMENTER": "mask"})
    try:
        async with await Bus.open(client_settings(router_endpoint), "test") as bus:
            await wait_healthy(bus, "perception", timeout_s=60)
            status = await bus.call(health("perception"), HealthRequest())
            assert (status.instance, status.details["segmenter"]) == ("p9", "mask")
            with pytest.raises(RemoteError) as err:
                await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug"))
            assert err.value.code == ErrorCode.MASK_MISSING
            reply = await _call(bus, SegmentRequest(frame=mug_frame, object_name="mug", segmenter="depth"))
            assert reply.segmenter == "depth"
    finally:
        assert stop_process(proc) == 0
