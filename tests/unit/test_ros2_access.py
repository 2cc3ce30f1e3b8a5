"""The robots' side of a secured ROS 2 run (issue 23, part 1): its grants, the bridge
configs written for it, the start-up message when no pose comes, and exit code 10."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from analysis.report_model import FailedProcess
from fleet.errors import EXIT_PROCESS_FAILED, EXIT_ROBOT_INPUT_MISSING, RobotInputMissingError
from fleet.net.acl import ROS2_SIM, ROS2DDS, grants
from fleet.scenario import Scenario, load_scenario
from fleet.wire.keys import Keys
from orchestration.outcome import exit_status
from orchestration.ros2_side import (
    config_name,
    connect_endpoints,
    fleet_topics,
    robot_input_missing,
    ros2_side_files,
)
from orchestration.security import write_access
from ros2_bridge.links import links_of
from ros2_bridge.process import missing_input_message
from tests.unit.test_exit_codes import _report

ROOT = Path(__file__).resolve().parents[2]
SETS = ("plant=ros2",
        'groups.0.robots.1.ros2={namespace = "tb3_2", cmd_type = '
        '"geometry_msgs/msg/TwistStamped"}',
        'groups.0.robots.3.ros2={pose_namespace = "", pose_topic = "/vrpn_mocap/tb3_4/pose"}')


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "paper_s1.toml", SETS)


def test_the_robots_side_may_publish_poses_and_read_commands_only(sc: Scenario) -> None:
    by = grants(sc, Keys("run1"))
    for name in (ROS2DDS, ROS2_SIM):
        g = by[name]
        assert set(g.put) == {"r1/pose", "tb3_2/pose", "r3/pose", "vrpn_mocap/tb3_4/pose"}
        # the commands, and the fleet's tf and markers for ROS tools (ros2_bridge.viz)
        assert set(g.sub) == {"r1/cmd_vel", "tb3_2/cmd_vel", "r3/cmd_vel", "r4/cmd_vel",
                              "tf", "formation_fleet/markers"}
        assert not g.token and not g.watch
        assert not any(k.startswith("fleet/") for k in (*g.put, *g.sub))
    # and nothing of it without ROS 2 robots
    plain = grants(load_scenario(ROOT / "scenarios" / "paper_s1.toml"), Keys("run1"))
    assert ROS2DDS not in plain and ROS2_SIM not in plain


def test_connect_endpoint_replaces_a_wildcard_host() -> None:
    assert connect_endpoints(["tcp/0.0.0.0:7447", "tcp/10.0.0.2:7448", "tcp/[::]:7449"],
                             host="fleet") == ["tcp/fleet:7447", "tcp/10.0.0.2:7448",
                                               "tcp/fleet:7449"]


def test_topics_of_a_bridge_are_its_namespace_s(sc: Scenario) -> None:
    poses, cmds = fleet_topics(sc)
    assert cmds == ["/r1/cmd_vel", "/tb3_2/cmd_vel", "/r3/cmd_vel", "/r4/cmd_vel"]
    assert "/vrpn_mocap/tb3_4/pose" in poses
    # on robot tb3_2 under its namespace: its own topics, as its own DDS side names them
    assert fleet_topics(sc, "tb3_2") == (["/pose"], ["/cmd_vel"])
    # r4's pose comes from the mocap PC's bridge, not from r4's
    assert fleet_topics(sc, "r4") == ([], ["/cmd_vel"])
    assert config_name("lab/tb3_1") == "ros2dds_bridge-lab_tb3_1.json5"


def test_bridge_configs_are_complete_and_secret(sc: Scenario, tmp_path: Path) -> None:
    acc = write_access(sc, Keys("run1"), tmp_path, ("tcp/127.0.0.1:7447",))
    files = ros2_side_files(sc, acc.credentials(ROS2DDS), ("tcp/127.0.0.1:7447",))
    assert set(files) == {"ros2dds_bridge.json5", "ros2dds_bridge-r1.json5",
                          "ros2dds_bridge-tb3_2.json5", "ros2dds_bridge-r3.json5",
                          "ros2dds_bridge-r4.json5"}
    for name in files:
        path = acc.dir / name
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        text = path.read_text()
        conf = json.loads(text[text.index("{"):])
        assert conf["mode"] == "client"
        assert conf["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
        auth = conf["transport"]["auth"]["usrpwd"]
        # the password the router's dictionary holds for user ros2dds
        assert f"{auth['user']}:{auth['password']}\n" in (acc.dir / "passwords.txt").read_text()
        allow = conf["plugins"]["ros2dds"]["allow"]
        assert allow["service_servers"] == allow["action_clients"] == []
    tb = json.loads(files["ros2dds_bridge-tb3_2.json5"].split("\n", 1)[1])
    assert tb["plugins"]["ros2dds"]["namespace"] == "/tb3_2"
    assert tb["plugins"]["ros2dds"]["allow"] == {
        "publishers": ["/pose"], "subscribers": ["/cmd_vel"], "service_servers": [],
        "service_clients": [], "action_servers": [], "action_clients": []}


class _Matching:
    def __init__(self, matching: bool) -> None:
        self.matching = matching


class _Pub:
    def __init__(self, matching: bool) -> None:
        self.matching_status = _Matching(matching)


def test_the_missing_input_message_says_what_was_heard(sc: Scenario) -> None:
    links = links_of(sc)
    msg = missing_input_message(links, 20.0)
    assert "4 robot(s): r1 (PoseStamped on 'r1/pose'), r2 (PoseStamped on 'tb3_2/pose')" in msg
    assert "nothing of the robots' side is connected" in msg
    links[1].publisher = _Pub(True)
    assert "subscribes to the command keys of r2" in missing_input_message(links, 20.0)
    links[2].on_pose_payload(b"\x00\x01\x00\x00junk")
    assert "rejected: r3 1" in missing_input_message(links, 20.0)


def test_exit_10_only_when_the_bridge_alone_failed_that_way(tmp_path: Path) -> None:
    s1 = load_scenario(ROOT / "scenarios" / "paper_s1.toml")
    bridge = FailedProcess(name="ros2_bridge", exit_code=10, why="exit code 10")
    r = _report(s1, failure="ros2_bridge exited", failed=[bridge])
    assert exit_status(r).code == EXIT_ROBOT_INPUT_MISSING == RobotInputMissingError.exit_code
    assert exit_status(r).meaning.startswith("robot input missing")
    other = FailedProcess(name="robot-r1", exit_code=1, why="exit code 1")
    both = _report(s1, failure="x", failed=[bridge, other])
    assert exit_status(both).code == EXIT_PROCESS_FAILED


def test_the_console_gets_the_bridge_s_whole_account(tmp_path: Path) -> None:
    log = tmp_path / "ros2_bridge.log"
    said = "robot input missing: no pose ... " + "r9 (PoseStamped on 'r9/pose'), " * 30
    log.write_text(f"INFO up\nros2_bridge: {said}\n")

    class Ch:
        name = "ros2_bridge"
        log_path = log

    failed = [FailedProcess(name="ros2_bridge", exit_code=10, why="exit code 10")]
    assert robot_input_missing(failed, [Ch()]) == said.strip()  # type: ignore[list-item]
    failed5 = [FailedProcess(name="ros2_bridge", exit_code=5, why="exit code 5")]
    assert robot_input_missing(failed5, [Ch()]) is None  # type: ignore[list-item]
