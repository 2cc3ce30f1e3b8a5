"""The CDR commands ros2_bridge sent to ROS 2 robots, recorded in run.mcap as ROS messages.

ros2_bridge logs each command's CDR bytes, exactly as it put them on the robot's ROS 2 key,
in its publish log under `Keys.ros2_cmd(<robot>)` (fleet.wire.keys). The recorder writes
them on the robot's ROS 2 command topic (e.g. ``/r1/cmd_vel``) with message encoding
``cdr`` and the type's ``ros2msg`` schema (the MCAP ros2 convention), so Foxglove and
rosbags decode them as the robot did. Only with `plant = "ros2"`; rosbags is imported then.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleet.scenario import Scenario
from fleet.wire.keys import Keys

# the category these channels are counted under (ros2_bridge counts its traffic so too)
CATEGORY = "ros2_cmd_vel"


@dataclass(frozen=True)
class CdrChannel:
    """Where a logged command goes: the ROS 2 topic, the type name
    (``geometry_msgs/msg/Twist``) and its ros2msg definition text."""

    topic: str
    type_name: str
    msgdef: str


def cdr_channels(scenario: Scenario, keys: Keys) -> dict[str, CdrChannel]:
    """The logged-command key of every robot -> its channel ({} unless plant = "ros2")."""
    if scenario.plant != "ros2":
        return {}
    from rosbags.typesys import Stores, get_typestore

    from fleet.scenario.ros2 import robot_ros2

    ts = get_typestore(Stores.ROS2_HUMBLE)  # Twist and TwistStamped are the same in Jazzy
    out: dict[str, CdrChannel] = {}
    defs: dict[str, str] = {}
    for rid in scenario.robot_ids():
        rr = robot_ros2(scenario, rid)
        if rr.cmd_type not in defs:
            defs[rr.cmd_type] = ts.generate_msgdef(rr.cmd_type, ros_version=2)[0]
        out[keys.ros2_cmd(rid)] = CdrChannel(rr.ros_topics()[0], rr.cmd_type,
                                             defs[rr.cmd_type])
    return out
