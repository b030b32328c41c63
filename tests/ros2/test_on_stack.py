"""On a real stack (the session's router + five services, and the ROS 2 role: separate processes):
``plan --bag`` gives the grasp ``plan --scene`` gives, ``plan --rerun`` writes a recording Rerun
reads back, and a ROS 2 peer on its own zenoh session drives the role over rmw_zenoh keys and
decodes what it publishes."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from cli.main import main
from database.scenes import bundled_scene
from shared.messages import decode, encode
from shared.scene import load_scene
from shared.wire.bridge import BridgeEvent
from shared.wire.common import Frame
from tests.helpers import DetachedStack, peer_settings, spawn, stop_process, wait_healthy
from tests.ros2.camera import TS, camera_messages, write_bag
from tests.ros2.test_messages import JAZZY_HASHES

POSE_KEY = ("0/aft/grasp_pose/geometry_msgs::msg::dds_::PoseStamped_/"
            "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
CLOUD_KEY = ("0/aft/object_cloud/sensor_msgs::msg::dds_::PointCloud2_/"
             "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5")
RESULT_KEY = f"0/aft/result/std_msgs::msg::dds_::String_/{JAZZY_HASHES['std_msgs/msg/String']}"


@pytest.fixture(scope="module")
def stack(shared_stack: DetachedStack) -> Iterator[DetachedStack]:
    """The shared stack with the ROS 2 role started beside it for this module (as ``up --ros2``
    starts it: a peer on the stack's router with the stack's keys)."""
    from cli.certs import signing_env
    from cli.stack import open_client, stack_keys_dir

    role = spawn("services.ros2_bridge", peer_settings(shared_stack.endpoint),
                 env=signing_env(stack_keys_dir(shared_stack.endpoint)))

    async def healthy() -> None:
        async with await open_client(shared_stack.endpoint, wait_s=10.0) as bus:
            await wait_healthy(bus, "ros2-bridge", 120.0)

    try:
        asyncio.run(healthy())
        yield shared_stack
    finally:
        stop_process(role)


@pytest.fixture(scope="module")
def mug():
    return load_scene(bundled_scene("mug_table")[0])


def _plan(stack, tmp_path, name: str, *flags: str) -> dict:
    out = tmp_path / name
    assert main(["plan", *flags, "--object", "mug", "--task", "drink some tea", "--out", str(out),
                 "--endpoint", stack.endpoint]) == 0
    return json.loads((out / "result.json").read_text())


def test_plan_on_a_bag_gives_the_grasp_of_the_scene_and_rerun_reads_the_recording(stack, mug, tmp_path, capfd):
    import rerun as rr

    hammer = load_scene(bundled_scene("hammer_table")[0])
    frames = [(0.0, hammer), (0.5, mug), (1.0, hammer)]
    scene_path = bundled_scene("mug_table")[0]
    on_scene = _plan(stack, tmp_path, "scene", "--scene", str(scene_path), "--progress")
    # each stage printed as it starts and as it ends, in pipeline order
    progress = [line.split("] ", 1)[1] for line in capfd.readouterr().err.splitlines() if line.startswith("[")]
    starts = [line.split(":")[0] for line in progress if line.endswith("...")]
    assert starts[:2] == ["perception", "task_reasoning"] or starts[:2] == ["task_reasoning", "perception"]
    assert starts[2:] == ["part_localisation", "part_matching", "transfer", "grasp_planning", "handover_pose"]
    assert sum(line.startswith(tuple(starts)) and ": done (" in line for line in progress) == 7
    # result.json names the camera's pose too: its optical frame in panda_link0
    cam = on_scene["camera"]
    assert (cam["frame_id"], cam["child_frame_id"]) == ("panda_link0", "camera_color_optical_frame")
    np.testing.assert_allclose(cam["position"], mug.T_world_camera[:3, 3], atol=1e-6)
    rrd = tmp_path / "out.rrd"
    for storage, depth in (("sqlite3", "32FC1"), ("mcap", "16UC1")):
        bag = write_bag(tmp_path / f"bag_{storage}", frames, storage=storage, depth_encoding=depth)
        extra = ["--rerun", str(rrd)] if storage == "sqlite3" else []
        on_bag = _plan(stack, tmp_path, storage, "--bag", str(bag), "--at", "0.5", "--quiet", *extra)
        a, b = on_scene["grasp"]["pose"], on_bag["grasp"]["pose"]
        assert a["frame_id"] == b["frame_id"] == "panda_link0" and b["child_frame_id"] == "panda_hand_tcp"
        assert on_bag["human_parts"] == on_scene["human_parts"] and on_bag["exemplar"] == on_scene["exemplar"]
        # the same grasp: 32-bit metres exactly the scene's depth, 16-bit millimetres within half a millimetre
        dist_m = np.linalg.norm(np.subtract(a["position"], b["position"]))
        angle_deg = np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(a["orientation"], b["orientation"]))))))
        print(f"{storage} ({depth}): grasp {dist_m * 1000:.3f} mm and {angle_deg:.3f} deg from the scene's")
        assert dist_m < 0.005 and angle_deg < 5.0, (storage, dist_m, angle_deg)
    reader = rr.chunk.RrdReader(rrd)
    assert [r.application_id for r in reader.recordings()] == ["aft-handover"]
    chunks = list(reader.stream())
    paths = {c.entity_path for c in chunks}
    assert any("trajectory" in c.timeline_names for c in chunks if c.entity_path == "/world/trajectory/gripper")
    for entity in ("/world/camera", "/world/camera/image/rgb", "/world/camera/image/depth", "/world/object/cloud",
                   "/world/grasps/chosen", "/world/grasps/candidates", "/world/handover",
                   "/world/trajectory/gripper", "/trajectory/q/panda_joint1"):
        assert entity in paths, (entity, sorted(paths))


def _session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _key(topic: str, msgtype: str) -> str:
    pkg, _, name = msgtype.split("/")
    return f"0{topic}/{pkg}::msg::dds_::{name}_/{JAZZY_HASHES[msgtype]}"


async def test_a_ros2_peer_drives_the_role_and_decodes_its_plan(stack, mug):
    received: dict[str, list[zenoh.Sample]] = {}

    def keep(sample: zenoh.Sample) -> None:
        received.setdefault(str(sample.key_expr), []).append(sample)

    session = _session(stack.endpoint)
    try:
        session.declare_subscriber("0/aft/**", zenoh.handlers.Callback(keep))
        session.declare_subscriber("aft/r1/perception/stream/frames", zenoh.handlers.Callback(keep))
        camera = camera_messages(mug, time.time_ns())
        request = bytes(TS.serialize_cdr(TS.types["std_msgs/msg/String"](data=json.dumps(
            {"object": "mug", "task": "drink some tea"})), "std_msgs/msg/String"))
        deadline = time.monotonic() + 240
        for k in range(2400):  # bounded: 0.1 s a round
            if len(received.get(RESULT_KEY, [])) >= 2 or time.monotonic() > deadline:
                break
            if k % 5 == 0:  # the camera at 2 Hz
                for topic, (msgtype, message) in camera.items():
                    session.put(_key(topic, msgtype), bytes(TS.serialize_cdr(message, msgtype)))
            if k == 10:  # not JSON: refused at once, with what a request is
                session.put(_key("/aft/request", "std_msgs/msg/String"),
                            bytes(TS.serialize_cdr(TS.types["std_msgs/msg/String"](data="mug please"),
                                                   "std_msgs/msg/String")))
            if k == 20:
                session.put(_key("/aft/request", "std_msgs/msg/String"), request)
                session.put("aft/r1/robot-bridge/stream/events", encode(BridgeEvent(
                    seq=1, t_ns=time.time_ns(), kind="handover", handover_id="h-ros", status="accepted")))
            await asyncio.sleep(0.1)
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0)
                  if r.ok is not None]
    finally:
        session.close()
    answers = [json.loads(TS.deserialize_cdr(r.payload.to_bytes(), "std_msgs/msg/String").data)
               for r in received.get(RESULT_KEY, [])]
    assert len(answers) == 2, (answers, sorted(received))
    refused, answer = answers
    assert not refused["ok"] and refused["error"]["code"] == "BAD_REQUEST" and refused["request"] == "mug please"
    assert answer["ok"], answer
    summary = answer["result"]
    # the PoseStamped on the documented key equals result.json's grasp, in panda_link0
    pose = TS.deserialize_cdr(received[POSE_KEY][-1].payload.to_bytes(), "geometry_msgs/msg/PoseStamped")
    p, q = pose.pose.position, pose.pose.orientation
    assert pose.header.frame_id == summary["grasp"]["pose"]["frame_id"] == "panda_link0"
    np.testing.assert_allclose([p.x, p.y, p.z], summary["grasp"]["pose"]["position"], atol=1e-6)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], summary["grasp"]["pose"]["orientation"], atol=1e-6)
    np.testing.assert_allclose(np.asarray(summary["grasp"]["T_world_grasp"])[:3, 3], [p.x, p.y, p.z], atol=1e-6)
    assert summary["camera"]["child_frame_id"] == "camera_color_optical_frame"
    np.testing.assert_allclose(summary["camera"]["position"], mug.T_world_camera[:3, 3], atol=1e-6)
    attachment = received[POSE_KEY][-1].attachment.to_bytes()
    assert len(attachment) == 33 and int.from_bytes(attachment[:8], "little") >= 1
    # the cloud: the mug's points in panda_link0 with the human-grasp heat as a field
    cloud = TS.deserialize_cdr(received[CLOUD_KEY][-1].payload.to_bytes(), "sensor_msgs/msg/PointCloud2")
    names = [f.name for f in cloud.fields]
    assert names == ["x", "y", "z", "human_grasp", "human_area"] and cloud.header.frame_id == "panda_link0"
    table = np.frombuffer(bytes(cloud.data), "<f4").reshape(cloud.width, len(names))
    mug_px = mug.instance_ids == 1 + next(k for k, o in enumerate(mug.objects) if o.object_class == "mug")
    truth = mug.points_world(mug_px)
    assert cloud.width > 500
    from scipy.spatial import cKDTree

    near = cKDTree(truth).query(table[:, :3])[0] < 0.005  # within 5 mm of a ground-truth mug point
    print(f"cloud: {cloud.width} points, {100 * near.mean():.1f} % within 5 mm of the mug's ground truth")
    assert near.mean() > 0.95
    heat, area = table[:, 3], table[:, 4].astype(bool)
    assert heat.min() >= 0 and heat.max() <= 1 and area.any() and not area.all()
    assert heat[area].mean() > heat[~area].mean()
    # the camera fed perception's frames stream
    frame, _ = decode(received["aft/r1/perception/stream/frames"][-1].payload.to_bytes(), Frame)
    np.testing.assert_array_equal(frame.rgb, mug.rgb)
    np.testing.assert_allclose(frame.T_world_camera, mug.T_world_camera, atol=1e-9)
    # the bridge's events come out as JSON strings
    events_key = _key("/aft/events", "std_msgs/msg/String")
    events = [json.loads(TS.deserialize_cdr(e.payload.to_bytes(), "std_msgs/msg/String").data)
              for e in received.get(events_key, [])]
    assert {"handover_id": "h-ros", "status": "accepted", "kind": "handover"}.items() <= events[0].items()
    # the trajectory and the markers arrived too; the liveliness tokens make `ros2 topic list` see the topics
    assert any(k.startswith("0/aft/trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_") for k in received)
    assert any(k.startswith("0/aft/grasp_markers/visualization_msgs::msg::dds_::MarkerArray_/RIHS01_")
               for k in received)
    assert any(t.endswith("/NN/%/%/aft_handover") for t in tokens), tokens
    pose_token = [t for t in tokens if "/MP/%/%/aft_handover/%aft%grasp_pose/geometry_msgs::msg::dds_::PoseStamped_/"
                  "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8/" in t]
    assert pose_token, tokens
    assert any("/MS/%/%/aft_handover/%camera%camera%color%image_raw/sensor_msgs::msg::dds_::Image_/" in t
               for t in tokens)
