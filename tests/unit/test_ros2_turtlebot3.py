"""TurtleBot3 out of the box (issue 23, part 2): the ROS distribution as one field,
fleet-wide topic patterns with per-robot overrides, odometry aligned to the world frame by
the offset of the first pose, and incoming frame ids checked."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from fleet.errors import ScenarioError
from fleet.scenario import load_scenario
from fleet.scenario.ros2 import ODOMETRY, POSE_STAMPED, TWIST, TWIST_STAMPED, robot_ros2
from ros2_bridge.align import compose, inverse, odom_offset
from ros2_bridge.links import links_of
from ros2_sim.sim import relative_to

ROOT = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
pose2 = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1))


def odom_cdr(x: float, y: float, phi: float, frame: str = "odom") -> bytes:
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                      frame_id=frame)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(phi / 2),
                                                      w=math.cos(phi / 2)))
    vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    msg = T["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="base_footprint",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec, angular=vec),
            covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, ODOMETRY))


def test_distro_sets_the_command_type_and_an_explicit_type_wins() -> None:
    jazzy = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml")
    assert {robot_ros2(jazzy, r).cmd_type for r in jazzy.robot_ids()} == {TWIST_STAMPED}
    humble = load_scenario(ROOT / "scenarios" / "turtlebot3_humble.toml")
    assert {robot_ros2(humble, r).cmd_type for r in humble.robot_ids()} == {TWIST}
    mixed = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml",
                          ('groups.0.robots.2.ros2={cmd_type = "geometry_msgs/msg/Twist"}',))
    assert robot_ros2(mixed, "tb3_3").cmd_type == TWIST
    assert robot_ros2(mixed, "tb3_1").cmd_type == TWIST_STAMPED


def test_fleet_patterns_and_per_robot_overrides() -> None:
    humble = load_scenario(ROOT / "scenarios" / "turtlebot3_humble.toml")
    r1 = robot_ros2(humble, "tb3_1")
    assert (r1.cmd_key, r1.pose_key, r1.pose_type, r1.pose_frame_id) == (
        "tb3_1/cmd_vel", "vrpn_mocap/tb3_1/pose", POSE_STAMPED, "world")
    r4 = robot_ros2(humble, "tb3_4")  # its own table overrides the fleet's pattern
    assert (r4.pose_key, r4.pose_type, r4.pose_frame_id) == ("tb3_4/odom", ODOMETRY, "odom")
    jazzy = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml")
    assert robot_ros2(jazzy, "tb3_2").cmd_frame_id == "base_link"
    assert robot_ros2(jazzy, "tb3_1").cmd_frame_id == "base_footprint"
    # one robot's keys clash with another's after the pattern: refused at load
    with pytest.raises(ScenarioError, match="already robot 'tb3_1'"):
        load_scenario(ROOT / "scenarios" / "turtlebot3_humble.toml",
                      ('ros2.pose_topic="/vrpn_mocap/pose"',))


def test_a_pattern_that_is_no_ros_name_is_refused_naming_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"ros2.cmd_topic"):
        load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml", ('ros2.cmd_topic="cmd"',))


@given(pose2, pose2)
def test_compose_and_inverse(a: tuple[float, float, float], b: tuple[float, float, float]) -> None:
    x, y, p = compose(compose(a, b), inverse(b))
    assert (x, y) == pytest.approx(a[:2], abs=1e-9)
    assert math.cos(p - a[2]) == pytest.approx(1.0, abs=1e-9)
    # the simulated robots' own (independent) relative pose agrees with the bridge's
    assert relative_to(a, compose(a, b))[:2] == pytest.approx(b[:2], abs=1e-9)


def test_odometry_from_zero_lands_on_the_start_pose_and_follows_it() -> None:
    jazzy = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml")
    ln = links_of(jazzy)[0]
    ln.start = (-0.66, 0.0, math.pi / 2)  # facing +y in the world
    assert ln.on_pose_payload(odom_cdr(0.0, 0.0, 0.0)) is None
    pose, _ = ln.newest()
    assert pose is not None
    assert (pose.x, pose.y, pose.phi) == pytest.approx((-0.66, 0.0, math.pi / 2))
    # 1 m straight ahead in odometry is 1 m along +y in the world
    assert ln.on_pose_payload(odom_cdr(1.0, 0.0, 0.0)) is None
    pose, _ = ln.newest()
    assert pose is not None
    assert (pose.x, pose.y) == pytest.approx((-0.66, 1.0))
    assert ln.odom_offset == pytest.approx(odom_offset(ln.start, (0.0, 0.0, 0.0)))
    # with odom_align = "none" the odometry is taken as world poses
    plain = links_of(load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml",
                                   ('ros2.odom_align="none"',)))[0]
    plain.on_pose_payload(odom_cdr(0.3, 0.2, 0.0))
    got, _ = plain.newest()
    assert got is not None and (got.x, got.y) == pytest.approx((0.3, 0.2))


def test_a_pose_in_the_wrong_frame_is_rejected_and_counted() -> None:
    jazzy = load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml")
    ln = links_of(jazzy)[0]
    bad = ln.on_pose_payload(odom_cdr(0.0, 0.0, 0.0, frame="map"))
    assert bad is not None and bad[0] == "frame_id" and "'map'" in bad[1] and "'odom'" in bad[1]
    assert ln.stats.bad_frames == 1 and ln.newest()[0] is None and ln.odom_offset is None
    # "" accepts any frame
    anyf = links_of(load_scenario(ROOT / "scenarios" / "turtlebot3_jazzy.toml",
                                  ('ros2.pose_frame_id=""',)))[0]
    assert anyf.on_pose_payload(odom_cdr(0.0, 0.0, 0.0, frame="map")) is None
