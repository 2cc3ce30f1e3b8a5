"""`formation-fleet ros2-bag`: a real run's recording (a short lockstep paper_s1, r2 on
TwistStamped) as a rosbag2 with the MCAP `ros2` profile, opened by rosbags' rosbag2
Reader with every message decoded: /tf, the markers and every robot's commands, in
simulated time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from tests.e2e.conftest import ROOT, SCENARIOS, run_orchestrator

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]


def test_a_recording_as_a_ros2_bag_opens_in_rosbags_with_every_message_decoded(
        tmp_path: Path) -> None:
    run = run_orchestrator(tmp_path / "run", "run", str(SCENARIOS / "paper_s1.toml"),
                           "--set", "duration_s=3", "--set",
                           'groups.0.robots.1.ros2={cmd_type = "geometry_msgs/msg/TwistStamped"}',
                           "--no-figures", timeout=240)
    assert (tmp_path / "run" / "run.mcap").is_file(), run.stderr[-2000:]
    bag = tmp_path / "bag"
    p = subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), "ros2-bag",
                        str(tmp_path / "run" / "run.mcap"), "--out", str(bag)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    ts = get_typestore(Stores.ROS2_JAZZY)
    seen: dict[str, int] = {}
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with files[0].open("rb") as f:
        mc = make_reader(f)
        assert mc.get_header().profile == "ros2"
        summary = mc.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/tf"] == "tf2_msgs/msg/TFMessage"
        assert types["/formation_fleet/markers"] == "visualization_msgs/msg/MarkerArray"
        assert types["/r1/cmd_vel"] == "geometry_msgs/msg/Twist"
        assert types["/r2/cmd_vel"] == "geometry_msgs/msg/TwistStamped"
        last_t = -1
        for conn, t, raw in reader.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)  # every message decodes
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.topic == "/tf":
                assert t >= last_t and {x.child_frame_id for x in msg.transforms} == {
                    "r1", "r2", "r3", "r4"}
                last_t = t
    # simulated time: 3 s of ground truth at 20 Hz, tf with each, markers at 1 Hz
    assert last_t <= 3.1e9 and seen["/tf"] >= 55
    assert 3 <= seen["/formation_fleet/markers"] <= 5
    assert seen["/r1/cmd_vel"] == seen["/r2/cmd_vel"] == seen["/tf"]
    # a second export into the same folder is refused, not merged
    again = subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), "ros2-bag",
                            str(tmp_path / "run" / "run.mcap"), "--out", str(bag)],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert again.returncode == 7 and "exists" in again.stderr
