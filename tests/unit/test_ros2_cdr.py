"""ros2_bridge.cdr against rosbags (an independent CDR implementation), byte for byte, and
the ROS 2 settings of a scenario (keys, validation errors)."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from fleet.errors import ScenarioError
from fleet.scenario import scenario_from_data
from fleet.scenario.ros2 import ODOMETRY, POSE_STAMPED, TWIST, TWIST_STAMPED, robot_keys, ros2_key
from ros2_bridge.cdr import (
    CdrError,
    decode_pose,
    encode_command,
    encode_twist,
    encode_twist_stamped,
    yaw_of,
)

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
frame_ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_/0123456789", max_size=19)


def rb_twist(v: float, w: float) -> Any:
    vec = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0),
                                        angular=vec(x=0.0, y=0.0, z=w))


def rb_header(stamp_ns: int, frame: str) -> Any:
    t = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=t, frame_id=frame)


def rb_pose(x: float, y: float, phi: float) -> Any:
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.3),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(phi / 2),
                                                      w=math.cos(phi / 2)))


def test_twist_is_the_header_and_six_little_endian_doubles() -> None:
    b = encode_twist(0.1, -0.5)
    assert len(b) == 52
    assert b[:4] == bytes([0x00, 0x01, 0x00, 0x00])
    assert struct.unpack("<6d", b[4:]) == (0.1, 0.0, 0.0, 0.0, 0.0, -0.5)
    assert b == bytes(TS.serialize_cdr(rb_twist(0.1, -0.5), TWIST))


@settings(max_examples=200, deadline=None)
@given(v=finite, w=finite)
def test_twist_equals_rosbags(v: float, w: float) -> None:
    assert encode_command(TWIST, v, w, 0, "") == bytes(TS.serialize_cdr(rb_twist(v, w), TWIST))


@pytest.mark.parametrize("frame", ["", "a", "ab", "abc", "abcd", "base_link", "base_footprint",
                                   "0123456"])
def test_twist_stamped_header_and_padding_equal_rosbags(frame: str) -> None:
    # frame_id lengths 0..14 put the Twist after 0..7 padding bytes: every case of the
    # 8-byte alignment after the header's string
    stamp = 1_765_000_000_123_456_789
    ours = encode_twist_stamped(0.2, 1.5, stamp, frame)
    ref = bytes(TS.serialize_cdr(T["geometry_msgs/msg/TwistStamped"](
        header=rb_header(stamp, frame), twist=rb_twist(0.2, 1.5)), TWIST_STAMPED))
    assert ours == ref
    body = 4 + 4 + 4 + 4 + len(frame) + 1
    assert len(ours) == body + (-(body - 4)) % 8 + 48


@settings(max_examples=200, deadline=None)
@given(v=finite, w=finite, stamp=st.integers(0, 2**31 * 10**9 - 1), frame=frame_ids)
def test_twist_stamped_equals_rosbags(v: float, w: float, stamp: int, frame: str) -> None:
    ref = bytes(TS.serialize_cdr(T["geometry_msgs/msg/TwistStamped"](
        header=rb_header(stamp, frame), twist=rb_twist(v, w)), TWIST_STAMPED))
    assert encode_command(TWIST_STAMPED, v, w, stamp, frame) == ref


@settings(max_examples=200, deadline=None)
@given(x=finite, y=finite, phi=st.floats(-math.pi + 1e-6, math.pi, allow_nan=False),
       stamp=st.integers(0, 2**31 * 10**9 - 1), frame=frame_ids, little=st.booleans())
def test_pose_stamped_from_rosbags(x: float, y: float, phi: float, stamp: int, frame: str,
                                   little: bool) -> None:
    msg = T["geometry_msgs/msg/PoseStamped"](header=rb_header(stamp, frame),
                                             pose=rb_pose(x, y, phi))
    got = decode_pose(POSE_STAMPED, bytes(TS.serialize_cdr(msg, POSE_STAMPED,
                                                           little_endian=little)))
    assert (got.x, got.y, got.stamp_ns, got.frame_id) == (x, y, stamp, frame)
    assert math.isclose(got.phi, phi, abs_tol=1e-9)


@settings(max_examples=100, deadline=None)
@given(x=finite, y=finite, phi=st.floats(-3.1, 3.1), frame=frame_ids, child=frame_ids,
       little=st.booleans())
def test_odometry_from_rosbags(x: float, y: float, phi: float, frame: str, child: str,
                               little: bool) -> None:
    vec = T["geometry_msgs/msg/Vector3"]
    msg = T["nav_msgs/msg/Odometry"](
        header=rb_header(42, frame), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=rb_pose(x, y, phi),
                                                        covariance=np.arange(36.0)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec(x=1.0, y=2.0, z=3.0),
                                               angular=vec(x=4.0, y=5.0, z=6.0)),
            covariance=np.ones(36)))
    got = decode_pose(ODOMETRY, bytes(TS.serialize_cdr(msg, ODOMETRY, little_endian=little)))
    assert (got.x, got.y, got.frame_id, got.stamp_ns) == (x, y, frame, 42)
    assert math.isclose(got.phi, phi, abs_tol=1e-9)


def test_yaw_of_quaternions() -> None:
    assert yaw_of(0, 0, 0, 1) == 0.0
    assert math.isclose(yaw_of(0, 0, 1, 0), math.pi)
    assert math.isclose(yaw_of(0, 0, math.sin(0.4), math.cos(0.4)), 0.8)
    # not normalised: same heading
    assert math.isclose(yaw_of(0, 0, 2 * math.sin(-1.0), 2 * math.cos(-1.0)), -2.0)


def test_bad_pose_payloads_are_cdr_errors() -> None:
    good = bytes(TS.serialize_cdr(T["geometry_msgs/msg/PoseStamped"](
        header=rb_header(1, "world"), pose=rb_pose(1.0, 2.0, 0.5)), POSE_STAMPED))
    with pytest.raises(CdrError, match="truncated"):
        decode_pose(POSE_STAMPED, good[:-1])
    with pytest.raises(CdrError, match="shorter than the CDR header"):
        decode_pose(POSE_STAMPED, b"\x00")
    with pytest.raises(CdrError, match="encapsulation"):
        decode_pose(POSE_STAMPED, b"\x00\x03\x00\x00" + good[4:])
    with pytest.raises(CdrError, match="string length"):
        decode_pose(POSE_STAMPED, good[:12] + struct.pack("<I", 10**6) + good[16:])
    # a Twist is not a PoseStamped
    with pytest.raises(CdrError):
        decode_pose(POSE_STAMPED, encode_twist(0.1, 0.2))


def test_keys_follow_zenoh_bridge_ros2dds() -> None:
    assert ros2_key("", "/cmd_vel") == "cmd_vel"
    assert ros2_key("tb3_1", "/cmd_vel") == "tb3_1/cmd_vel"
    assert ros2_key("", "/vrpn_mocap/tb3_1/pose") == "vrpn_mocap/tb3_1/pose"
    assert robot_keys("r1", None) == ("r1/cmd_vel", "r1/pose")


def _scenario(ros2: dict[str, Any], ros2_b: dict[str, Any] | None = None) -> Any:
    return scenario_from_data({
        "name": "ros2_keys", "plant": "ros2",
        "groups": [{"id": "g", "robots": [
            {"id": "a", "start": [0.0, 0.0, 0.0], "goal": [0.5, 0.0], "ros2": ros2},
            {"id": "b", "start": [0.0, 0.5, 0.0], "goal": [0.5, 0.5],
             **({"ros2": ros2_b} if ros2_b is not None else {})}]}]})


def test_scenario_ros2_settings() -> None:
    sc = _scenario({"namespace": "", "cmd_topic": "/tb3_1/cmd_vel",
                    "cmd_type": TWIST_STAMPED, "pose_topic": "/vrpn_mocap/tb3_1/pose",
                    "pose_namespace": ""})
    a = sc.robot_by_id("a")
    assert robot_keys("a", a.ros2) == ("tb3_1/cmd_vel", "vrpn_mocap/tb3_1/pose")
    assert robot_keys("b", sc.robot_by_id("b").ros2) == ("b/cmd_vel", "b/pose")


@pytest.mark.parametrize(("ros2", "ros2_b", "words"), [
    ({"cmd_topic": "cmd_vel"}, None, ["cmd_topic", '"cmd_vel"', "absolute"]),
    ({"pose_topic": "/pose/"}, None, ["pose_topic", '"/pose/"', "trailing"]),
    ({"namespace": "/tb3"}, None, ["namespace", '"/tb3"', "without leading"]),
    ({"cmd_type": "Twist"}, None, ["cmd_type", '"Twist"', "geometry_msgs/msg/Twist"]),
    ({"pose_type": "geometry_msgs/msg/Pose"}, None, ["pose_type", "nav_msgs/msg/Odometry"]),
    ({"namespace": "b"}, None, ["robots[1].ros2", "'b/cmd_vel'", "robot 'a'"]),
    ({"namespace": "x", "pose_topic": "/p"}, {"namespace": "y", "pose_namespace": "x",
                                               "pose_topic": "/p"}, ["pose key 'x/p'"]),
])
def test_scenario_ros2_errors_name_field_value_and_rule(ros2: dict[str, Any],
                                                        ros2_b: dict[str, Any] | None,
                                                        words: list[str]) -> None:
    with pytest.raises(ScenarioError) as err:
        _scenario(ros2, ros2_b)
    for w in words:
        assert w in str(err.value)
