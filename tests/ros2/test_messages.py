"""rmw_zenoh names, CDR conversions and type hashes on known answers."""

from __future__ import annotations

import numpy as np
import pytest

from services.ros2_bridge.rmw import Attachment, NodeName, dds_type_name, fully_qualified, topic_key
from services.ros2_bridge.service import parse_request
from shared import ros_msgs

# Published RIHS01 hashes of the Jazzy definitions (share/<pkg>/msg/<Type>.json of a Jazzy install; String's
# is the one rmw_zenoh's design document uses in its examples).
JAZZY_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "sensor_msgs/msg/PointCloud2": "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}
STRING_HASH = JAZZY_HASHES["std_msgs/msg/String"]


@pytest.mark.parametrize(("msgtype", "published"), sorted(JAZZY_HASHES.items()))
def test_type_hashes_are_the_published_jazzy_values(msgtype, published):
    assert ros_msgs.type_hash(msgtype) == published


def test_keys_are_the_design_documents_examples():
    assert dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"
    assert topic_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert topic_key(0, fully_qualified("chatter", "/robot1"), "std_msgs/msg/String", STRING_HASH) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"


def test_liveliness_tokens_are_the_design_documents_examples():
    listener = NodeName(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "", "listener")
    assert listener.node_token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert listener.entity_token(10, "MS", "/chatter", "std_msgs/msg/String", STRING_HASH) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,10:,:,:,,")
    talker = NodeName(2, "8b20917502ee955ac4476e0266340d5c", 0, "", "talker")
    assert talker.entity_token(10, "MP", "/chatter", "std_msgs/msg/String", STRING_HASH, qos="::,7:,:,:,,") == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,7:,:,:,,")


def test_attachment_is_33_bytes_little_endian_and_round_trips():
    a = Attachment(sequence=7, source_ns=1_700_000_000_123_456_789, gid=bytes(range(16)))
    data = a.encode()
    assert len(data) == 33 and data[:8] == (7).to_bytes(8, "little") and data[16] == 16
    assert Attachment.decode(data) == a
    with pytest.raises(ValueError):
        Attachment.decode(data[:20])


def test_pose_stamped_round_trips_through_cdr_with_ros_quaternion_order():
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about z
    T[:3, 3] = [0.5, -0.2, 0.3]
    m = ros_msgs.deserialize(ros_msgs.serialize(ros_msgs.pose_stamped(T, "panda_link0", 1_500_000_000)),
                             "geometry_msgs/msg/PoseStamped")
    assert m.header.frame_id == "panda_link0" and (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
    q = m.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(ros_msgs.matrix_of_pose(m.pose), T, atol=1e-12)


def test_point_cloud_carries_xyz_and_extra_fields():
    pts = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    heat = np.linspace(0, 1, 50, dtype=np.float32)
    cloud = ros_msgs.deserialize(ros_msgs.serialize(ros_msgs.point_cloud2(pts, "panda_link0", human_grasp=heat)),
                                 "sensor_msgs/msg/PointCloud2")
    fields = ros_msgs.point_cloud2_fields(cloud)
    assert list(fields) == ["x", "y", "z", "human_grasp"] and cloud.point_step == 16 and cloud.width == 50
    np.testing.assert_array_equal(np.stack([fields["x"], fields["y"], fields["z"]], 1), pts)
    np.testing.assert_array_equal(fields["human_grasp"], heat)
    with pytest.raises(ros_msgs.RosMessageError, match="values for"):
        ros_msgs.point_cloud2(pts, "panda_link0", human_grasp=heat[:3])


def _image(array: np.ndarray, encoding: str, pad: int = 0):
    """An Image with ``pad`` bytes of padding at the end of each row."""
    h, w = array.shape[:2]
    rows = np.frombuffer(np.ascontiguousarray(array).tobytes(), np.uint8).reshape(h, -1)
    padded = np.hstack([rows, np.full((h, pad), 0xAB, np.uint8)])
    return ros_msgs.msg("sensor_msgs/msg/Image", header=ros_msgs.header("cam"), height=h, width=w, encoding=encoding,
                        is_bigendian=0, step=padded.shape[1], data=padded.reshape(-1))


def test_depth_images_in_millimetres_and_metres_with_row_padding():
    mm = np.array([[0, 1000], [1234, 65535]], dtype="<u2")
    np.testing.assert_allclose(ros_msgs.depth_image_m(_image(mm, "16UC1", pad=4)), [[0, 1.0], [1.234, 65.535]],
                               rtol=1e-6)
    m = np.array([[0.0, 0.5], [np.nan, 2.25]], dtype="<f4")
    np.testing.assert_array_equal(ros_msgs.depth_image_m(_image(m, "32FC1", pad=8)), m)
    with pytest.raises(ros_msgs.RosMessageError, match="16UC1"):
        ros_msgs.depth_image_m(_image(m, "32FC3"))


def test_colour_images_in_rgb_and_bgr_orders():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(ros_msgs.colour_image(_image(rgb, "rgb8", pad=2)), rgb)
    np.testing.assert_array_equal(ros_msgs.colour_image(_image(rgb[:, :, ::-1], "bgr8")), rgb)
    with pytest.raises(ros_msgs.RosMessageError, match="yuv422"):
        ros_msgs.colour_image(_image(rgb, "yuv422"))
    short = _image(rgb, "rgb8")
    short.height = 5
    with pytest.raises(ros_msgs.RosMessageError, match="does not fit"):
        ros_msgs.colour_image(short)


def test_tf_tree_chains_edges_both_ways_and_names_missing_frames():
    a_b, b_c = np.eye(4), np.eye(4)
    a_b[:3, 3] = [1.0, 0, 0]
    b_c[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    b_c[:3, 3] = [0, 2.0, 0]
    tree = ros_msgs.TfTree()
    tree.add(ros_msgs.msg("tf2_msgs/msg/TFMessage", transforms=[ros_msgs.transform_stamped(a_b, "a", "b"),
                                                                ros_msgs.transform_stamped(b_c, "/b", "c")]))
    np.testing.assert_allclose(tree.lookup("a", "c"), a_b @ b_c, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("c", "a"), np.linalg.inv(a_b @ b_c), atol=1e-12)
    with pytest.raises(ros_msgs.RosMessageError, match="no transform from d to a"):
        tree.lookup("a", "d")


@pytest.mark.parametrize(("text", "match"), [("mug", "not JSON"), ('{"object": "mug"}', "a request is"),
                                            ('{"object": " ", "task": "x"}', "a request is"),
                                            ("x" * 5000, "at most")])
def test_bad_requests_are_refused_with_what_a_request_is(text, match):
    with pytest.raises(ValueError, match=match):
        parse_request(text)
    assert parse_request('{"object": " mug ", "task": "drink tea"}') == {"object": "mug", "task": "drink tea"}


def test_humble_peers_get_the_placeholder_hash_and_any_hash_reaches_our_subscriptions():
    import json
    import threading

    import zenoh

    from services.ros2_bridge.node import RosNode

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([]))
    with zenoh.open(conf) as session:
        humble, jazzy = (RosNode(session, name=f"n_{d}", distro=d) for d in ("humble", "jazzy"))
        got: list[str] = []
        arrived = threading.Event()
        key = jazzy.subscribe("/chatter", "std_msgs/msg/String", lambda m: (got.append(m.data), arrived.set()))
        assert key == "0/chatter/std_msgs::msg::dds_::String_/*"
        pub = humble.publisher("chatter", "std_msgs/msg/String")
        assert pub.key == "0/chatter/std_msgs::msg::dds_::String_/TypeHashNotSupported"
        assert pub.token_key.endswith("/MP/%/%/n_humble/%chatter/std_msgs::msg::dds_::String_/TypeHashNotSupported/"
                                      "::,10:,:,:,,")
        pub.publish(ros_msgs.string("from humble"))
        assert arrived.wait(5.0) and got == ["from humble"]
        humble.close()
        jazzy.close()


def test_a_latched_tf_static_published_before_we_joined_still_arrives():
    import json
    import threading

    import zenoh
    import zenoh.ext

    from services.ros2_bridge.node import RosNode
    from services.ros2_bridge.rmw import topic_key

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("timestamping/enabled", "true")  # an advanced publisher needs it (rmw_zenoh enables it)
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    with zenoh.open(conf) as session:
        key = topic_key(0, "/tf_static", "tf2_msgs/msg/TFMessage", ros_msgs.type_hash("tf2_msgs/msg/TFMessage"))
        latched = zenoh.ext.declare_advanced_publisher(session, key, cache=zenoh.ext.CacheConfig(max_samples=1),
                                                       publisher_detection=True)
        latched.put(ros_msgs.serialize(ros_msgs.msg("tf2_msgs/msg/TFMessage", transforms=[
            ros_msgs.transform_stamped(T, "panda_link0", "camera_link")])))
        tree, arrived, plain = ros_msgs.TfTree(), threading.Event(), threading.Event()
        node = RosNode(session)
        node.subscribe("/tf_static", "tf2_msgs/msg/TFMessage", lambda m: plain.set())  # volatile: misses it
        node.subscribe("/tf_static", "tf2_msgs/msg/TFMessage", lambda m: (tree.add(m), arrived.set()),
                       transient_local=True)
        assert arrived.wait(5.0) and not plain.wait(0.5)
        np.testing.assert_allclose(tree.lookup("panda_link0", "camera_link"), T, atol=1e-12)
        node.close()
        latched.undeclare()


def test_humble_and_jazzy_lay_out_every_type_we_carry_alike():
    """Humble peers get the Jazzy CDR: for these types the two distributions' fields are the same
    (Marker only gained the ARROW_STRIP constant)."""
    from services.ros2_bridge.service import CAMERA_INFO, IMAGE, OUTPUTS

    humble, jazzy = ros_msgs.typestore("humble"), ros_msgs.typestore("jazzy")
    carried = {*OUTPUTS.values(), IMAGE, CAMERA_INFO, "tf2_msgs/msg/TFMessage", "sensor_msgs/msg/JointState",
               "visualization_msgs/msg/Marker"}
    for msgtype in sorted(carried):
        assert humble.fielddefs[msgtype][1] == jazzy.fielddefs[msgtype][1], msgtype
