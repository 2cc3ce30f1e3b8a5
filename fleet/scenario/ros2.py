"""The ROS 2 side of a scenario (`plant = "ros2"`, see docs/ROS2.md): per robot, where its
velocity commands go and where its pose comes from, as ROS 2 topics reached through
zenoh-bridge-ros2dds; fleet-wide, the bridge's start-up wait and command watchdog.

zenoh-bridge-ros2dds maps a ROS 2 topic to the Zenoh key made of the topic name without its
leading slash, under the bridge's namespace if it has one: topic `/cmd_vel` of a bridge
started with namespace `tb3_1` is the key `tb3_1/cmd_vel`; `ros2_key` computes it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, Strict, field_validator

from fleet.faults import ConfigModel

if TYPE_CHECKING:  # schema imports this module: the types only, for the checker
    from fleet.scenario.fail import Fail
    from fleet.scenario.schema import Scenario

SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]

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


# ROS 2 distribution -> the velocity command type TurtleBot3's bringup subscribes to
DISTRO_CMD_TYPE = {"humble": TWIST, "jazzy": TWIST_STAMPED}
# header.frame_id a pose is expected in, by type (the bridge does not transform frames:
# motion capture publishes in the world frame, odometry in "odom", aligned by odom_align)
DEFAULT_FRAME = {POSE_STAMPED: "world", ODOMETRY: "odom"}
ID = "{id}"  # placeholder of a fleet-wide pattern, replaced by each robot's id


def _pattern_topic(value: str | None) -> str | None:
    if value is not None:
        _topic(value.replace(ID, "x"))
    return value


def _pattern_namespace(value: str | None) -> str | None:
    if value is not None:
        _namespace(value.replace(ID, "x"))
    return value


class _Topics(ConfigModel):
    """The topic fields a robot may set and the fleet may give as patterns ("{id}": the
    robot's id). None: the fleet's value (for a robot), the built-in default (fleet).

    namespace: the zenoh-bridge-ros2dds namespace of the command topic ("": none);
    pose_namespace: the same for the pose topic (None: as namespace); cmd_type: Twist or
    TwistStamped (None: from ros2.distro, else Twist); cmd_frame_id: header.frame_id of a
    TwistStamped; pose_frame_id: the header.frame_id an incoming pose must carry (None:
    "world" for PoseStamped, "odom" for Odometry; "": not checked); odom_align: how an
    Odometry pose becomes a world pose, "start" (the offset that puts the first odometry
    pose on the robot's scenario start pose) or "none" (odometry already in the world frame)."""

    namespace: str | None = None
    cmd_topic: str | None = None
    cmd_type: CmdType | None = None
    cmd_frame_id: str | None = None
    pose_topic: str | None = None
    pose_type: PoseType | None = None
    pose_namespace: str | None = None
    pose_frame_id: str | None = None
    odom_align: Literal["start", "none"] | None = None

    _check_topics = field_validator("cmd_topic", "pose_topic")(_pattern_topic)
    _check_namespaces = field_validator("namespace", "pose_namespace")(_pattern_namespace)


class Ros2Robot(_Topics):
    """One robot's ROS 2 topics, each field overriding the fleet's (`[ros2]`)."""


class Ros2(_Topics):
    """The bridge process of `plant = "ros2"` and the fleet-wide topic patterns. [s].

    distro: the robots' ROS 2 distribution ("humble": Twist commands, "jazzy":
    TwistStamped, TurtleBot3's defaults; an explicit cmd_type wins); pose_wait_s: at
    start-up, how long it waits for every robot's first pose before it gives up;
    watchdog_s: a robot whose last command is older than this gets zero velocity (None:
    robot.command_timeout_s); stamp: the time a pose refers to, "receipt" (when the bridge
    got it: no clock shared with the pose's source needed) or "header" (its header.stamp,
    taken as wall-clock time: needs synchronised clocks); transport: how the robots'
    topics are keyed on Zenoh, "bridge" (zenoh-bridge-ros2dds: the topic name, CDR
    payload, no attachment) or "rmw_zenoh" (robots running rmw_zenoh_cpp: keys
    `<domain_id>/<topic>/<type>/<RIHS01 hash>`, an attachment on every sample, liveliness
    tokens of the ROS graph; fleet.rmw_zenoh); domain_id: the ROS_DOMAIN_ID of rmw_zenoh
    keys (0..232). The topic fields (namespace,
    cmd_topic, ...) are patterns for every robot, "{id}" its id; a robot's own
    `ros2` table overrides them field by field."""

    distro: Literal["humble", "jazzy"] | None = None
    transport: Literal["bridge", "rmw_zenoh"] = "bridge"
    domain_id: SInt = Field(default=0, ge=0, le=232)
    pose_wait_s: SFloat = Field(default=20.0, gt=0)
    watchdog_s: SFloat | None = Field(default=None, gt=0)
    stamp: Literal["receipt", "header"] = "receipt"


@dataclass(frozen=True)
class RobotRos2:
    """One robot's resolved ROS 2 side: every field set (fleet.scenario.ros2.robot_ros2)."""

    cmd_key: str
    pose_key: str
    transport: str
    domain_id: int
    namespace: str
    pose_namespace: str
    cmd_topic: str
    cmd_type: str
    cmd_frame_id: str
    pose_topic: str
    pose_type: str
    pose_frame_id: str
    odom_align: str

    def ros_topics(self) -> tuple[str, str]:
        """(command, pose) topics by their full ROS 2 names (namespace included)."""
        return ("/" + ros2_key(self.namespace, self.cmd_topic),
                "/" + ros2_key(self.pose_namespace, self.pose_topic))


TF = "tf2_msgs/msg/TFMessage"
MARKERS = "visualization_msgs/msg/MarkerArray"
TF_TOPIC = "/tf"
MARKERS_TOPIC = "/formation_fleet/markers"


def viz_keys(scn: Scenario) -> tuple[str, str]:
    """(tf key, markers key) of the fleet's ROS-side view (ros2_bridge.viz) on the robots'
    transport."""
    r = scn.ros2
    if r.transport == "rmw_zenoh":
        from fleet.rmw_zenoh import topic_key

        return (topic_key(r.domain_id, TF_TOPIC, TF),
                topic_key(r.domain_id, MARKERS_TOPIC, MARKERS))
    return ros2_key("", TF_TOPIC), ros2_key("", MARKERS_TOPIC)


def ros2_key(namespace: str, topic: str) -> str:
    """The zenoh-bridge-ros2dds key of ROS 2 topic `topic` (absolute) under `namespace`
    ("" = none): `ros2_key("tb3_1", "/cmd_vel") == "tb3_1/cmd_vel"`."""
    name = topic.lstrip("/")
    return f"{namespace}/{name}" if namespace else name


def resolve_robot(robot_id: str, cfg: Ros2Robot | None, fleet: Ros2 | None = None) -> RobotRos2:
    """Robot `robot_id`'s ROS 2 side: its own fields, else the fleet's patterns with
    "{id}" replaced, else the defaults (namespace = the id, /cmd_vel, /pose)."""
    own, common = cfg or Ros2Robot(), fleet or Ros2()

    def pick(name: str, default: str | None) -> str | None:
        for src in (own, common):
            v = getattr(src, name)
            if v is not None:
                return str(v).replace(ID, robot_id)
        return default

    ns = pick("namespace", robot_id) or ""
    pose_ns = pick("pose_namespace", ns) or ""
    cmd_topic = pick("cmd_topic", "/cmd_vel") or "/cmd_vel"
    pose_topic = pick("pose_topic", "/pose") or "/pose"
    distro = DISTRO_CMD_TYPE.get(common.distro or "", TWIST)
    pose_type = pick("pose_type", POSE_STAMPED) or POSE_STAMPED
    cmd_type = pick("cmd_type", distro) or distro
    cmd_key, pose_key = ros2_key(ns, cmd_topic), ros2_key(pose_ns, pose_topic)
    if common.transport == "rmw_zenoh":  # the topic's full name, keyed as rmw_zenoh keys it
        from fleet.rmw_zenoh import topic_key

        cmd_key = topic_key(common.domain_id, "/" + cmd_key, cmd_type)
        pose_key = topic_key(common.domain_id, "/" + pose_key, pose_type)
    return RobotRos2(
        cmd_key=cmd_key, pose_key=pose_key, transport=common.transport,
        domain_id=common.domain_id, namespace=ns, pose_namespace=pose_ns, cmd_topic=cmd_topic,
        cmd_type=cmd_type,
        cmd_frame_id=pick("cmd_frame_id", "base_footprint") or "",
        pose_topic=pose_topic, pose_type=pose_type,
        pose_frame_id=pick("pose_frame_id", DEFAULT_FRAME[pose_type]) or "",
        odom_align=pick("odom_align", "start") or "start")


def robot_ros2(scn: Scenario, robot_id: str) -> RobotRos2:
    """Robot `robot_id`'s resolved ROS 2 side in scenario `scn`."""
    return resolve_robot(robot_id, scn.robot_by_id(robot_id).ros2, scn.ros2)


def robot_keys(robot_id: str, cfg: Ros2Robot | None,
               fleet: Ros2 | None = None) -> tuple[str, str]:
    """(command key, pose key) of robot `robot_id` with its ROS 2 settings (None: defaults)."""
    r = resolve_robot(robot_id, cfg, fleet)
    return r.cmd_key, r.pose_key


def check_ros2(scn: Scenario, fail: Fail) -> None:
    """No two robots share a command key or a pose key (one robot's commands would drive
    the other, or its poses be taken for the other's)."""
    seen: dict[str, tuple[str, str]] = {}
    for k, g in enumerate(scn.groups):
        for i, rob in enumerate(g.robots):
            rr = resolve_robot(rob.id, rob.ros2, scn.ros2)
            for name in ("cmd_topic", "pose_topic", "namespace", "pose_namespace"):
                value = getattr(rr, name)
                rule = _TOPIC if name.endswith("topic") else _NAMESPACE
                if not rule.match(value):
                    raise fail(f"groups[{k}].robots[{i}].ros2.{name}",
                               "is not a valid ROS 2 name once the fleet's pattern is "
                               f"applied to robot {rob.id!r}", value)
            for what, key in zip(("cmd", "pose"), robot_keys(rob.id, rob.ros2, scn.ros2),
                                 strict=True):
                if key in seen:
                    other, other_what = seen[key]
                    raise fail(f"groups[{k}].robots[{i}].ros2",
                               f"{what} key {key!r} is already robot {other!r}'s "
                               f"{other_what} key: give the robots different namespaces or "
                               "topics", show=False)
                seen[key] = (rob.id, what)
