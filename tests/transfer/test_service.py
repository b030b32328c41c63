"""The transfer service over a real zenoh router, with the committed weights and the exemplar library."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from services.transfer.alignment import part_centres
from services.transfer.evaluation import TEST_SEED, random_pose, render_partial
from services.transfer.service import TransferService, TransferSettings
from services.transfer.training import generated_shape
from shared.bus import Bus, RemoteError
from shared.channels import rpc
from shared.errors import ErrorCode
from shared.settings import load_settings
from shared.wire.common import PartPair
from shared.wire.transfer import RetrieveRequest, TransferReply, TransferRequest
from tests.helpers import peer_settings, running, wait_healthy

CHANNEL = rpc("transfer", "transfer")


@pytest.fixture(scope="module")
def hammer_view():
    """A partial view of a procedural test hammer in a random pose, its camera, part centres and the
    per-point ground truth (on the handle)."""
    rng = np.random.default_rng(0)
    q = generated_shape("hammer", TEST_SEED)
    points, nearest, eye = render_partial(q, rng, n_points=1500)
    pose = random_pose(rng)
    world = pose.apply(points)
    labels = q.part_labels[nearest]
    return (world.astype(np.float32), pose.apply(eye[None])[0], part_centres(world, labels, q.part_names),
            labels == q.part_names.index("handle"))


def request(points, camera, centres, **kw) -> TransferRequest:
    return TransferRequest(points=points, camera_position=camera, exemplar_id=kw.pop("exemplar_id", "hammer-hammer"),
                           part_mapping=[PartPair(query_part="handle", exemplar_part="handle"),
                                         PartPair(query_part="head", exemplar_part="head")],
                           query_part_centres=centres, **kw)


async def test_transfer_over_zenoh(router_endpoint, tmp_path, hammer_view) -> None:
    points, camera, centres, on_handle = hammer_view
    settings = load_settings(TransferSettings, exemplars=["hammer-hammer"], cache_dir=tmp_path)
    async with running(TransferService, peer_settings(router_endpoint), settings) as svc:
        assert svc.transferer is not None and svc.transferer.model is not None
        async with await Bus.open(peer_settings(router_endpoint), "client") as bus:
            await wait_healthy(bus, "transfer")
            reply: TransferReply = await bus.call(CHANNEL, request(points, camera, centres), timeout_s=60)
            assert reply.human_heat.shape == (len(points),) and reply.human_area.shape == (len(points),)
            assert reply.method == "diffusion_net" and reply.feature == "xyz" and reply.model == "transfer_xyz"
            assert reply.alignment.method == "part_axis" and reply.alignment.scale > 0
            assert {"alignment", "operators", "network", "lookup", "total"} <= reply.timings_ms.keys()
            T = reply.alignment.T_exemplar_world
            np.testing.assert_allclose(T[:3, :3], reply.alignment.scale * reply.alignment.rotation, atol=1e-9)
            area = reply.human_area
            assert 0.05 < area.mean() < 0.9
            assert on_handle[area].mean() > 0.8  # the predicted grasp area lies on the query's handle
            assert ((reply.human_heat >= 0) & (reply.human_heat <= 1)).all()

            # several clients share the one worker
            replies = await asyncio.gather(*(bus.call(CHANNEL, request(points[i::3], camera, centres),
                                                      timeout_s=60) for i in range(3)))
            assert [len(r.human_area) for r in replies] == [len(points[i::3]) for i in range(3)]

            # duplicate points are merged; each copy gets its original's label
            doubled = np.concatenate([points, points[:100]])
            rep = await bus.call(CHANNEL, request(doubled, camera, centres), timeout_s=60)
            np.testing.assert_array_equal(rep.human_area[-100:], rep.human_area[:100])

            async def code_of(req: TransferRequest) -> str:
                with pytest.raises(RemoteError) as err:
                    await bus.call(CHANNEL, req, timeout_s=30)
                return err.value.code

            assert await code_of(request(points, camera, centres, exemplar_id="nope")) == ErrorCode.NOT_FOUND
            assert await code_of(request(points[:5], camera, centres)) == "CLOUD_TOO_SMALL"
            same = np.repeat(points[:1], 200, axis=0)
            assert await code_of(request(same, camera, centres)) == "CLOUD_TOO_SMALL"
            bad_part = request(points, camera, centres,
                               alignment_parts=[PartPair(query_part="handle", exemplar_part="blade")])
            assert await code_of(bad_part) == "UNKNOWN_PART"
            wrong_normals = request(points, camera, centres, normals=np.zeros((3, 3), np.float32))
            assert await code_of(wrong_normals) == ErrorCode.INVALID_ARGUMENT

            # without part centres: the PCA fallback, and with the table's up also the upright search,
            # whose better fit is kept
            pca = await bus.call(CHANNEL, request(points, camera, {}), timeout_s=60)
            both = await bus.call(CHANNEL, request(points, camera, {}, up=np.array([0.0, 0.0, 1.0])), timeout_s=60)
            assert pca.alignment.method == "principal_axis" and both.alignment.method in ("principal_axis", "upright")
            assert both.alignment.chamfer_m <= pca.alignment.chamfer_m
            # the service still answers after the errors
            ok = await bus.call(CHANNEL, request(points[::2], camera, centres), timeout_s=60)
            assert len(ok.human_area) == len(points[::2])


async def test_retrieve_ranks_by_shape_leaves_classes_out_and_whole_parts_transfer(router_endpoint, tmp_path,
                                                                                   hammer_view) -> None:
    points, camera, centres, on_handle = hammer_view
    settings = load_settings(TransferSettings, exemplars=["hammer-hammer", "mug-drink", "pan-cook"],
                             cache_dir=tmp_path, method="xyz_nearest")
    async with (running(TransferService, peer_settings(router_endpoint), settings),
                await Bus.open(peer_settings(router_endpoint), "client") as bus):
        await wait_healthy(bus, "transfer")
        reply = await bus.call(rpc("transfer", "retrieve"), RetrieveRequest(points=points), timeout_s=60)
        assert reply.ranked[0].exemplar_id == "hammer-hammer"
        assert reply.ranked[0].human_parts == ["handle"] and reply.ranked[0].part_names == ["handle", "head"]
        assert 0 < reply.confidence <= reply.ranked[0].similarity
        hammer = reply.ranked[0]  # its nearest view places its head on the view's head, not on its handle
        assert hammer.task == "hammer" and set(hammer.part_centres) == {"handle", "head"}
        head_truth = points[~on_handle].mean(axis=0)
        head, handle = (np.asarray(hammer.part_centres[p]) for p in ("head", "handle"))
        assert np.linalg.norm(head - head_truth) < 0.5 * np.linalg.norm(handle - head_truth)
        left_out = await bus.call(rpc("transfer", "retrieve"),
                                  RetrieveRequest(points=points, exclude_classes=["hammer"], top_k=1))
        assert len(left_out.ranked) == 1 and left_out.ranked[0].object_class != "hammer"
        # the whole handle, not the hand-sized patch: more of the handle's points, none elsewhere
        patch = await bus.call(CHANNEL, request(points, camera, centres))
        whole = await bus.call(CHANNEL, request(points, camera, centres, area_parts=["handle"]))
        assert whole.human_area[on_handle].mean() > max(0.9, patch.human_area[on_handle].mean())
        assert whole.human_area[~on_handle].mean() < 0.1
        np.testing.assert_array_equal(whole.human_heat, whole.human_area.astype(np.float32))
        with pytest.raises(RemoteError) as err:
            await bus.call(CHANNEL, request(points, camera, centres, area_parts=["blade"]))
        assert err.value.code == "UNKNOWN_PART"
    excluded = load_settings(TransferSettings, {"AFT_TRANSFER_EXCLUDE_CLASSES": "hammer,pan"}, cache_dir=tmp_path,
                             method="xyz_nearest", exemplars=["hammer-hammer", "mug-drink", "pan-cook"])
    async with running(TransferService, peer_settings(router_endpoint), excluded) as svc:
        assert svc.transferer is not None and set(svc.transferer.exemplars) == {"mug-drink"}
