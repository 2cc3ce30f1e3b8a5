"""The ROS 2 side of a scenario (`plant = "ros2"`, see docs/ROS2.md): per robot, where its
velocity commands go and where its pose comes from, as ROS 2 topics reached through
zenoh-bridge-ros2dds; fleet-wide, the bridge's start-up wait and command watchdog.

zenoh-bridge-ros2dds maps a ROS 2 topic to the Zenoh key made of the topic name without its
leading slash, under the bridge's namespace if it has one: topic `/cmd_vel` of a bridge
started with namespace `tb3_1` is the key `tb3_1/cmd_vel`; `ros2_key` computes it.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, Strict, field_validator

from fleet.faults import ConfigModel

if TYPE_CHECKING:  # schema imports this module: the types only, for the checker
    from fleet.scenario.fail import Fail
    from fleet.scenario.schema import Scenario

SFloat = Annotated[float, Strict()]

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"

CmdType = Literal["geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"]
PoseType = Literal["geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"]

# A ROS 2 topic name as this bridge accepts it: absolute, tokens of letters, digits and
# underscores separated by single slashes (no '~' or substitutions: they need a node).
_TOPIC = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")
# A namespace: the same tokens, given without leading or trailing slash ("" = none).
_NAMESPACE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")


def _topic(value: str) -> str:
    if not _TOPIC.match(value):
        raise ValueError("must be an absolute ROS 2 topic name such as /cmd_vel (tokens of "
                         "letters, digits and _ after single slashes, no trailing slash)")
    return value


def _namespace(value: str | None) -> str | None:
    if value is not None and not _NAMESPACE.match(value):
        raise ValueError("must be a ROS 2 namespace without leading or trailing slash, such "
                         "as tb3_1 or lab/tb3_1 (\"\" for none)")
    return value


class Ros2Robot(ConfigModel):
    """One robot's ROS 2 topics. namespace: the zenoh-bridge-ros2dds namespace its command
    topic is under (None: the robot's id; "": none); pose_namespace: the same for its pose
    topic (None: as namespace). cmd_frame_id: header.frame_id of a TwistStamped."""

    namespace: str | None = None
    cmd_topic: str = "/cmd_vel"
    cmd_type: CmdType = "geometry_msgs/msg/Twist"
    cmd_frame_id: str = "base_footprint"
    pose_topic: str = "/pose"
    pose_type: PoseType = "geometry_msgs/msg/PoseStamped"
    pose_namespace: str | None = None

    _check_topics = field_validator("cmd_topic", "pose_topic")(_topic)
    _check_namespaces = field_validator("namespace", "pose_namespace")(_namespace)


class Ros2(ConfigModel):
    """The bridge process of `plant = "ros2"`. [s].

    pose_wait_s: at start-up, how long it waits for every robot's first pose before it
    gives up; watchdog_s: a robot whose last command is older than this gets zero velocity
    (None: robot.command_timeout_s); stamp: the time a pose refers to, "receipt" (when the
    bridge got it: no clock shared with the pose's source needed) or "header" (its
    header.stamp, taken as wall-clock time: needs synchronised clocks)."""

    pose_wait_s: SFloat = Field(default=20.0, gt=0)
    watchdog_s: SFloat | None = Field(default=None, gt=0)
    stamp: Literal["receipt", "header"] = "receipt"


def ros2_key(namespace: str, topic: str) -> str:
    """The zenoh-bridge-ros2dds key of ROS 2 topic `topic` (absolute) under `namespace`
    ("" = none): `ros2_key("tb3_1", "/cmd_vel") == "tb3_1/cmd_vel"`."""
    name = topic.lstrip("/")
    return f"{namespace}/{name}" if namespace else name


def robot_keys(robot_id: str, cfg: Ros2Robot | None) -> tuple[str, str]:
    """(command key, pose key) of robot `robot_id` with its ROS 2 settings (None: defaults)."""
    c = cfg or Ros2Robot()
    ns = robot_id if c.namespace is None else c.namespace
    pose_ns = ns if c.pose_namespace is None else c.pose_namespace
    return ros2_key(ns, c.cmd_topic), ros2_key(pose_ns, c.pose_topic)


def check_ros2(scn: Scenario, fail: Fail) -> None:
    """No two robots share a command key or a pose key (one robot's commands would drive
    the other, or its poses be taken for the other's)."""
    seen: dict[str, tuple[str, str]] = {}
    for k, g in enumerate(scn.groups):
        for i, rob in enumerate(g.robots):
            for what, key in zip(("cmd", "pose"), robot_keys(rob.id, rob.ros2), strict=True):
                if key in seen:
                    other, other_what = seen[key]
                    raise fail(f"groups[{k}].robots[{i}].ros2",
                               f"{what} key {key!r} is already robot {other!r}'s "
                               f"{other_what} key: give the robots different namespaces or "
                               "topics", show=False)
                seen[key] = (rob.id, what)
