"""rmw_zenoh's names, checked against the examples of its ``docs/design.md``.

The oracle strings are copied from rmw_zenoh's design document (section "Graph
Cache" and "Topic and Service name mapping"): the ``talker``/``listener`` demo
nodes on ``ROS_DOMAIN_ID=2``, published there as what rmw_zenoh_cpp declares.
No ROS 2 installation exists on this machine; these are the closest thing to one.
"""

from __future__ import annotations

import struct

import pytest
import xxhash

from navkf.errors import DecodeError
from navkf.ros2 import graph
from navkf.ros2.messages import dds_type_name, type_hash

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
# design.md, "Graph Cache", examples using the demo_nodes_cpp package
DOC_LISTENER = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_TALKER_PUB = (
    "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
)
DOC_LISTENER_SUB = (
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
)


def test_string_hash_of_the_design_doc_is_rosbags_hash() -> None:
    # the doc's chatter key names this hash for std_msgs/msg/String: rosbags computes it too
    assert type_hash("std_msgs/msg/String") == STRING_HASH
    assert dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"


def test_data_keys_match_the_design_doc_examples() -> None:
    dds = "std_msgs::msg::dds_::String_"
    assert graph.data_key(0, "/chatter", dds, STRING_HASH) == (
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    topic = graph.fully_qualified("/robot1", "talker", "chatter")
    assert topic == "/robot1/chatter"
    assert graph.data_key(0, topic, dds, STRING_HASH) == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )


def test_node_token_matches_the_design_doc() -> None:
    token = graph.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener")
    assert token == DOC_LISTENER


def test_publisher_token_matches_the_design_doc() -> None:
    token = graph.publisher_token(
        2,
        "8b20917502ee955ac4476e0266340d5c",
        0,
        10,
        "/",
        "talker",
        "/chatter",
        "std_msgs::msg::dds_::String_",
        STRING_HASH,
        graph.Qos(depth=7),  # rclcpp's default publisher: RELIABLE, VOLATILE, KEEP_LAST 7
    )
    assert token == DOC_TALKER_PUB


@pytest.mark.parametrize(
    ("qos", "text"),
    [
        (graph.Qos(depth=10), "::,10:,:,:,,"),  # the listener's subscription in the doc
        (graph.Qos(), "::,:,:,:,,"),  # all of rmw_zenoh's defaults: every field empty
        (graph.Qos(reliability=2, durability=1, depth=5), "2:1:,5:,:,:,,"),
        (graph.Qos(history=2, deadline=(1, 500)), "::2,:1,500:,:,,"),
        (graph.Qos(liveliness=3, liveliness_lease=(2, 0)), "::,:,:,:3,2,0"),
    ],
)
def test_qos_string_is_qos_to_keyexpr(qos: graph.Qos, text: str) -> None:
    assert graph.qos_string(qos) == text


def test_private_and_namespaced_topics() -> None:
    assert graph.fully_qualified("/demo", "navkf", "~/odometry") == "/demo/navkf/odometry"
    assert graph.fully_qualified("/", "navkf", "~/odometry") == "/navkf/odometry"
    assert graph.fully_qualified("/a/b", "n", "x") == "/a/b/x"
    assert graph.fully_qualified("/a", "n", "/abs") == "/abs"
    assert graph.mangle("/demo/navkf/odometry") == "%demo%navkf%odometry"


def test_parse_token_reads_every_field_of_the_doc_examples() -> None:
    node = graph.parse_token(DOC_LISTENER)
    assert (node.domain_id, node.zid, node.node_id, node.entity_id, node.kind) == (
        2,
        "aac3178e146ba6f1fc6e6a4085e77f21",
        "0",
        "0",
        "NN",
    )
    assert (node.enclave, node.namespace, node.node, node.topic) == ("/", "/", "listener", "")
    sub = graph.parse_token(DOC_LISTENER_SUB)
    assert (sub.kind, sub.entity_id, sub.topic, sub.msgtype) == (
        "MS",
        "10",
        "/chatter",
        "std_msgs/msg/String",
    )
    assert (sub.type_hash, sub.qos) == (STRING_HASH, "::,10:,:,:,,")


@pytest.mark.parametrize(
    "key",
    [
        "navkf/demo/alive",
        "@ros2_lv/0/zid/0/0/XX/%/%/node",  # unknown entity kind
        "@ros2_lv/x/zid/0/0/NN/%/%/node",  # domain is not a number
        "@ros2_lv/0/zid/0/1/MP/%/%/node",  # an endpoint without its topic
        "@ros2_lv/0/zid/0/0/NN/%/%/node/extra",
    ],
)
def test_parse_token_refuses_what_is_not_an_rmw_zenoh_token(key: str) -> None:
    with pytest.raises(DecodeError):
        graph.parse_token(key)


def test_gid_is_xxh3_128_of_the_token_low_half_first() -> None:
    token = DOC_TALKER_PUB
    gid = graph.gid_of(token)
    # xxhash's canonical digest is the 128-bit value big-endian: high 64 bits first
    canonical = xxhash.xxh3_128_digest(token.encode())
    assert len(gid) == 16
    assert gid[:8] == canonical[8:][::-1]  # low64, little-endian
    assert gid[8:] == canonical[:8][::-1]  # high64, little-endian
    assert graph.gid_of(token + "x") != gid


def test_attachment_is_seq_stamp_length_gid_little_endian() -> None:
    gid = bytes(range(16))
    data = graph.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33
    assert data[:8] == (7).to_bytes(8, "little")
    assert data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 16
    assert data[17:] == gid
    meta = graph.parse_attachment(data)
    assert (meta.sequence_number, meta.source_timestamp_ns, meta.gid) == (
        7,
        1_700_000_000_123_456_789,
        gid,
    )
    with pytest.raises(DecodeError):
        graph.parse_attachment(data[:-1])
    with pytest.raises(DecodeError):
        graph.parse_attachment(struct.pack("<qqB16s", 1, 2, 15, gid))


@pytest.mark.parametrize(
    ("namespace", "ok"),
    [
        ("/", True),
        ("/demo", True),
        ("/a/b_2", True),
        ("demo", False),
        ("/demo/", False),
        ("/rover-7", False),
        ("/7up", False),
        ("//x", False),
    ],
)
def test_namespace_rules(namespace: str, ok: bool) -> None:
    assert (graph.namespace_problem(namespace) is None) is ok


def test_node_name_rules() -> None:
    assert graph.name_problem("navkf") is None
    assert graph.name_problem("nav_kf2") is None
    for bad in ("", "2nav", "nav-kf", "nav/kf"):
        assert graph.name_problem(bad) is not None
