"""rmw_zenoh's wire layout (fleet.rmw_zenoh) against what rmw_zenoh's source defines
(rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, attachment_helpers.cpp) and against
independent implementations: rosbags for the RIHS01 type hashes, zenoh-ext's own
serialiser for the attachment, xxhash's canonical XXH3-128 for the GID."""

from __future__ import annotations

import struct

import pytest
import zenoh.ext as zext
from hypothesis import given
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from fleet.rmw_zenoh import (
    ATTACHMENT_SIZE,
    DEFAULT_QOS,
    TYPE_HASH,
    AttachmentError,
    dds_type,
    decode_attachment,
    encode_attachment,
    gid_of,
    topic_key,
)
from fleet.scenario import load_scenario
from ros2_bridge.links import links_of
from ros2_bridge.rmw import NODE_NAME, graph_tokens
from tests.unit.test_ros2_access import ROOT


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
def test_type_hashes_are_rosbags_rihs01(store: Stores) -> None:
    ts = get_typestore(store)
    for name, h in TYPE_HASH.items():
        assert ts.hash_rihs01(name) == h, name
    # the values issue 23 quotes from a ROS 2 installation
    assert TYPE_HASH["geometry_msgs/msg/Twist"].startswith("RIHS01_9c45bf16")
    assert TYPE_HASH["geometry_msgs/msg/TwistStamped"].startswith("RIHS01_5f0fcd4f")


def test_data_key_expression() -> None:
    assert dds_type("geometry_msgs/msg/Twist") == "geometry_msgs::msg::dds_::Twist_"
    assert topic_key(3, "/tb3_1/cmd_vel", "geometry_msgs/msg/Twist") == (
        "3/tb3_1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TYPE_HASH["geometry_msgs/msg/Twist"])


@given(st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1), st.binary(min_size=16, max_size=16))
def test_attachment_is_zenoh_ext_serialisation(seq: int, stamp: int, gid: bytes) -> None:
    ours = encode_attachment(seq, stamp, gid)
    theirs = zext.z_serialize((zext.Int64(seq), zext.Int64(stamp), gid)).to_bytes()
    assert ours == theirs and len(ours) == ATTACHMENT_SIZE == 33
    assert decode_attachment(ours) == (seq, stamp, gid)


def test_a_bad_attachment_is_refused() -> None:
    good = encode_attachment(1, 2, bytes(16))
    for bad in (good[:-1], good + b"\x00", good[:16] + b"\x0f" + good[17:]):
        with pytest.raises(AttachmentError):
            decode_attachment(bad)
    with pytest.raises(AttachmentError):
        encode_attachment(1, 2, bytes(15))


def test_gid_is_xxh3_128_low_then_high_little_endian() -> None:
    # XXH3-128 of the empty input (xxHash's test vector): 99aa06d3014798d8 6001c324468d497f
    assert gid_of("") == struct.pack("<QQ", 0x6001C324468D497F, 0x99AA06D3014798D8)


def test_the_bridge_s_tokens_follow_the_documented_layout() -> None:
    sc = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml",
                       ('ros2.transport="rmw_zenoh"', "ros2.domain_id=7"))
    links = links_of(sc)
    zid = "a1b2c3d4e5f60718293a4b5c6d7e8f90"
    toks = graph_tokens(zid, 7, links)
    assert toks[0] == f"@ros2_lv/7/{zid}/0/0/NN/%/%/{NODE_NAME}"
    assert len(toks) == 1 + 2 * len(links)
    parts = toks[1].split("/")
    # AdminSpace, DomainId, Zid, Nid, Id, EntityStr, Enclave, Namespace, NodeName,
    # TopicName, TopicType, TopicTypeHash, TopicQoS
    assert parts == ["@ros2_lv", "7", zid, "0", "1", "MP", "%", "%", NODE_NAME,
                     "%tb3_1%cmd_vel", "geometry_msgs::msg::dds_::TwistStamped_",
                     TYPE_HASH["geometry_msgs/msg/TwistStamped"], DEFAULT_QOS]
    sub = toks[2].split("/")
    assert sub[4:6] == ["2", "MS"] and sub[9:11] == ["%tb3_1%odom",
                                                     "nav_msgs::msg::dds_::Odometry_"]
    # the GID the bridge's command attachments carry is its publisher token's
    assert links[0].source_gid == gid_of(toks[1])
    assert len({t.split("/")[4] for t in toks[1:]}) == len(toks) - 1  # entity ids unique


def test_tf_and_markers_keys_follow_the_transport() -> None:
    from fleet.scenario.ros2 import viz_keys

    path = ROOT / "scenarios" / "turtlebot3_jazzy.toml"
    assert viz_keys(load_scenario(path)) == ("tf", "formation_fleet/markers")
    tf, markers = viz_keys(load_scenario(path, ('ros2.transport="rmw_zenoh"',)))
    assert tf == "0/tf/tf2_msgs::msg::dds_::TFMessage_/" + TYPE_HASH["tf2_msgs/msg/TFMessage"]
    assert markers.startswith("0/formation_fleet/markers/visualization_msgs::msg::dds_::")
